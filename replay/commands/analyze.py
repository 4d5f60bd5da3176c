"""`survey-replay analyze` (not yet implemented)."""
from __future__ import annotations

import argparse

from ..errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("args", nargs="*")


def run(args: argparse.Namespace) -> int:
    raise UsageError("'analyze' is not implemented yet")
