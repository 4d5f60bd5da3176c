"""Which topics serve which role, and the log's conventions: the reading configuration."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..errors import ConfigError
from .dvl_layout import FIELD_PATH

ROLE_FIELDS = ("dvl", "heading", "images", "altitude", "ground_truth", "navsat", "depth")


@dataclass(frozen=True)
class TopicSelection:
    """Topics named for roles (None: detected from the message types) and conventions.

    dvl_field: the field path of the velocity vector inside the DVL topic's messages
    (`velocity.mean`; needs `dvl`), so that any type can serve (`replay.logs.dvl_layout`).
    frame: "enu" (ROS REP 103/105: world ENU, body FLU) or "ned" (world NED, body FRD,
    converted to ENU / FLU at read time). heading_units: "deg" or "rad", for plain
    std_msgs/Float64 compass headings. Validated at construction (ConfigError naming the field).
    """

    dvl: str | None = None
    dvl_field: str | None = None
    heading: str | None = None
    images: str | None = None
    altitude: str | None = None
    ground_truth: str | None = None
    navsat: str | None = None       # geodetic fixes or a declared origin (replay.geo.anchor)
    depth: str | None = None        # the vehicle's depth, m positive down (std_msgs/Float64)
    frame: Literal["enu", "ned"] = "enu"
    heading_units: Literal["deg", "rad"] = "deg"

    def __post_init__(self) -> None:
        if self.frame not in ("enu", "ned"):
            raise ConfigError("frame", f"{self.frame!r}: use 'enu' or 'ned'")
        if self.heading_units not in ("deg", "rad"):
            raise ConfigError("heading_units", f"{self.heading_units!r}: use 'deg' or 'rad'")
        for role in ROLE_FIELDS:
            name = getattr(self, role)
            if name is not None and not (isinstance(name, str) and name):
                raise ConfigError(role, f"{name!r}: a topic name is a non-empty string")
        if self.dvl_field is not None:
            if self.dvl is None:
                raise ConfigError("dvl_field", f"{self.dvl_field!r}: a field path needs the DVL topic "
                                               "(TOPIC:FIELD.PATH)")
            if not (isinstance(self.dvl_field, str) and FIELD_PATH.match(self.dvl_field)):
                raise ConfigError("dvl_field", f"{self.dvl}:{self.dvl_field}: the field path must be "
                                               "dot-separated field names, e.g. /dvl:velocity.mean")

    def named(self) -> dict[str, str]:
        """{role: topic} of the roles named explicitly."""
        return {r: getattr(self, r) for r in ROLE_FIELDS if getattr(self, r) is not None}
