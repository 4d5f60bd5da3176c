"""argparse value types shared by the sub-commands: each raises ArgumentTypeError with
a short reason, which argparse prints after the option's name (exit 2)."""
from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def number(text: str, what: str = "value") -> float:
    """A finite float."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{what}: {text!r} is not a finite number")
    return v


def positive(text: str) -> float:
    """A finite float > 0."""
    v = number(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return v


def non_negative(text: str) -> float:
    """A finite float >= 0."""
    v = number(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be zero or positive, got {text}")
    return v


def fov_deg(text: str) -> float:
    """A camera field of view in degrees, in (0, 180)."""
    v = number(text, "field of view")
    if not 0 < v < 180:
        raise argparse.ArgumentTypeError(f"the field of view must be in (0, 180) degrees, got {text}")
    return v


def integer_at_least(low: int, what: str = "value") -> Callable[[str], int]:
    """An int >= low; `what` names it in the message."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer {what}") from None
        if n < low:
            raise argparse.ArgumentTypeError(f"{what} must be at least {low}, got {n}")
        return n
    parse.__name__ = f"integer_at_least_{low}"
    return parse
