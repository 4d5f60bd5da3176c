"""Coverage of a flown survey: the planned area inferred from the flown pattern
(`planned_area`), the image footprints on the seabed, and the coverage holidays, seabed inside
the planned area that no image covers (`holidays`); the stage that makes them (`stage`) and the
re-plan's passes over them (`infill`). Local ENU metres."""
from __future__ import annotations

from .holidays import Holiday, find_holidays
from .planned_area import PlannedArea, planned_area
from .result import Coverage

__all__ = ["Coverage", "Holiday", "PlannedArea", "find_holidays", "planned_area"]
