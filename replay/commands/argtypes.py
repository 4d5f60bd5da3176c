"""argparse value types shared by the sub-commands: each raises ArgumentTypeError with
a short reason, which argparse prints after the option's name (exit 2). And the sensor-model
options shared by `survey-replay LOG` and `design`, declared once (`MODEL_OPTIONS`)."""
from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from dataclasses import dataclass

#: Values that start with a minus and a digit, including comma lists ("-33.86,151.21",
#: "-3,-1,2,4"): argparse by itself takes only "-1" or "-.5" for a value, and anything else
#: that starts with "-" for an option. The `=` form (--origin=-33.86,151.21) always works.
NEGATIVE_VALUE = re.compile(r"^-\d+(\.\d*)?([eE][-+]?\d+)?(,[-+]?[\d.]+([eE][-+]?\d+)?)*$|^-\.\d+")


def accept_negative_values(parser: argparse.ArgumentParser) -> None:
    """Let the parser take NEGATIVE_VALUE strings as option values (none of its options is
    named like a number). argparse keeps the matcher in an attribute of the parser; where a
    Python lacks it, the `=` form still works."""
    if hasattr(parser, "_negative_number_matcher"):
        parser._negative_number_matcher = NEGATIVE_VALUE


def lat_lon(text: str) -> tuple[float, float]:
    """LAT,LON in decimal degrees (a WGS 84 origin: finite, in range, not 0,0)."""
    from ..geo import OriginError, parse_lat_lon

    try:
        return parse_lat_lon(text)
    except OriginError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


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


def angle_deg(text: str) -> float:
    """A finite angle in degrees."""
    return number(text, "angle")


def topic_field(text: str) -> tuple[str, str | None]:
    """TOPIC or TOPIC:FIELD.PATH (ROS names hold no ':'), as (topic, field path or None)."""
    topic, sep, path = text.partition(":")
    if not topic:
        raise argparse.ArgumentTypeError(f"{text!r}: give TOPIC or TOPIC:FIELD.PATH (e.g. /dvl:velocity.mean)")
    if sep and not path:
        raise argparse.ArgumentTypeError(f"{text!r}: the field path after ':' is empty "
                                         "(e.g. /dvl:velocity.mean)")
    return topic, (path if sep else None)


# ---------------------------------------------------------------- the sensor-model options
@dataclass(frozen=True)
class ModelOption:
    """A sensor-model option: its flag (and older aliases), the configuration field it sets
    (argparse `dest`, `replay.analysis.config.ModelConfig`), its value type, and the model's
    default in the option's units."""

    flag: str
    field: str
    parse: Callable[[str], float]
    metavar: str
    help: str
    default: float
    from_log: str = ""                     # where an analysis takes it from when not given
    aliases: tuple[str, ...] = ()


def _model_options() -> tuple[ModelOption, ...]:
    from crlb.sensors import DEG, SensorModel

    m = SensorModel()
    return (
        ModelOption("--sigma-v", "sigma_v_mps", positive, "M/S", "DVL velocity noise per axis, m/s",
                    m.sigma_v, "the DVL messages' velocity covariance where filled"),
        ModelOption("--sigma-h", "sigma_h_deg", positive, "DEG", "compass (heading) noise, degrees",
                    round(m.sigma_h / DEG, 12), "the heading messages' yaw covariance where filled"),
        ModelOption("--camera-sigma0", "camera_sigma0_deg", positive, "DEG",
                    "camera noise at full footprint separation (gamma = 1), degrees",
                    round(m.sigma_c0 / DEG, 12), aliases=("--sigma-c0",)),
        ModelOption("--gamma-exponent", "gamma_exponent", non_negative, "K",
                    "exponent of the camera noise law sigma0 * gamma^K", m.gamma_exponent),
    )


MODEL_OPTIONS = _model_options()
#: Model configuration field -> its flag (for error messages).
MODEL_FLAGS = {o.field: o.flag for o in MODEL_OPTIONS}


def add_model_options(group: argparse._ArgumentGroup, *, from_log: bool, from_report: bool = False) -> None:
    """Add --sigma-v, --sigma-h, --camera-sigma0 and --gamma-exponent to a parser group.

    from_log: an analysis of a log (the default None means: from the log where it says, else
    the model's default); otherwise (design) the default is the model's value. from_report
    (design): the parsed default is None, so that a value not given can come from a report
    (`--noise-from`), else the model's value (`MODEL_OPTIONS` default).
    """
    for o in MODEL_OPTIONS:
        if from_log:
            where = f"{o.from_log}, else {o.default:g}" if o.from_log else f"{o.default:g}"
            group.add_argument(o.flag, *o.aliases, dest=o.field, type=o.parse, default=None, metavar=o.metavar,
                               help=f"{o.help} (default: {where})")
        else:
            tail = ", or the report's with --noise-from)" if from_report else ")"
            group.add_argument(o.flag, *o.aliases, dest=o.field, type=o.parse,
                               default=None if from_report else o.default, metavar=o.metavar,
                               help=f"{o.help} (default {o.default:g}{tail}")
