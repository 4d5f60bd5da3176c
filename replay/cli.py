"""Command line of survey-replay (exit codes: docs/exit-codes.md): argument parsing and dispatch only.

    survey-replay LOG [options]          # same as: survey-replay analyze LOG
    survey-replay batch LOG... --out DIR [--scheduler ADDRESS | --workers N]
    survey-replay info LOG
    survey-replay design [options]
    survey-replay simulate OUT [options]
"""
from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from . import __version__
from .errors import SurveyReplayError
from .output.native_stderr import filtered_native_stderr

COMMANDS = {
    "analyze": ("replay.commands.analyze", "analyse a survey log: flown vs re-planned CRLB, recording, report"),
    "batch": ("replay.commands.batch", "analyse a campaign of logs on a dask cluster (survey-replay[dask])"),
    "info": ("replay.commands.info", "show a log's format, duration, topics and detected roles"),
    "design": ("replay.commands.design", "sweep boustrophedon spacings (d, h) and pick a survey plan"),
    "simulate": ("replay.commands.simulate", "write a synthetic survey log (MCAP, ROS 1 bag, ROS 2 bag)"),
}
ISSUES_URL = "https://github.com/survey-replay/survey-replay/issues"


class _Parser(argparse.ArgumentParser):
    """argparse that exits 2 with a one-line message (no usage dump)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="survey-replay", description=__doc__,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"survey-replay {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        importlib.import_module(module).add_arguments(p)
    return parser


def normalise_argv(argv: list[str]) -> list[str]:
    """`survey-replay LOG ...` means `survey-replay analyze LOG ...`."""
    if argv and argv[0] not in COMMANDS and argv[0] not in ("-h", "--help", "--version"):
        return ["analyze", *argv]
    return argv


def main(argv: Sequence[str] | None = None) -> int:
    args_list = normalise_argv(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    if not args_list:
        parser.print_help()
        return 2
    args = parser.parse_args(args_list)
    try:
        module = importlib.import_module(COMMANDS[args.command][0])
        with filtered_native_stderr():       # libjpeg's "Corrupt JPEG data" lines stay off the terminal
            return int(module.run(args) or 0)
    except SurveyReplayError as exc:
        print(f"survey-replay: error: {' '.join(str(exc).split())}", file=sys.stderr)   # one line
        return exc.exit_code
    except KeyboardInterrupt:
        print("survey-replay: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # `survey-replay info LOG | head`: the reader went away; not an error of ours.
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except Exception as exc:  # a bug, not an input problem
        import traceback

        print(f"survey-replay: internal error: {type(exc).__name__}: {exc}\n"
              f"This is a bug in survey-replay; please report it at {ISSUES_URL} with the "
              "traceback below.", file=sys.stderr)
        traceback.print_exc()
        return 1


if __name__ == "__main__":
    sys.exit(main())
