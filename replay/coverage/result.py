"""The coverage stage's result."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .holidays import Holiday
from .planned_area import DEFINITION, PlannedArea

HOLIDAY_DEFINITION = ("seabed inside the planned area that no readable image's footprint covers (footprints at "
                      "the SLAM poses and the nodes' altitudes), on a raster of cell_m, opened by one cell; "
                      "regions of at least min_area_m2")


@dataclass(frozen=True)
class Coverage:
    """footprints (n, 4, 2) ENU m of every node's image (NaN where unreadable or no image);
    area: the planned area (None: not a boustrophedon, or no images; `reason`); holidays,
    largest first; cell_m and min_area_m2 of the search; warnings for the report."""

    footprints: np.ndarray
    area: PlannedArea | None
    holidays: tuple[Holiday, ...]
    cell_m: float
    min_area_m2: float
    reason: str | None = None
    warnings: tuple[str, ...] = ()

    @property
    def holiday_area_m2(self) -> float:
        return float(sum(h.area_m2 for h in self.holidays))

    def as_dict(self) -> dict:
        """The report's `coverage` block."""
        if self.area is None:
            return {"checked": False, "reason": self.reason, "holidays": []}
        return {"checked": True, "planned_area_m2": round(self.area.area_m2, 6),
                "planned_area_definition": DEFINITION, "swath_across_m": round(self.area.swath_m, 6),
                "planned_area_outlines_m": [np.round(p, 6).tolist() for p in self.area.outlines_m()],
                "holiday_definition": HOLIDAY_DEFINITION, "cell_m": self.cell_m, "min_area_m2": self.min_area_m2,
                "holiday_count": len(self.holidays), "holiday_area_m2": round(self.holiday_area_m2, 6),
                "holiday_fraction": round(self.holiday_area_m2 / self.area.area_m2, 6) if self.area.area_m2 else None,
                "holidays": [h.as_dict() for h in self.holidays]}
