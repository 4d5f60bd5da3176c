"""The names of the analysis stages: what observers hear in their events, and the keys of the
report's `timings_s` (docs/report.md), so each value is part of the report's contract."""
from __future__ import annotations

from enum import StrEnum


class Stage(StrEnum):
    """One stage of `run_analysis`, in the order they run (ground truth and the design sweep
    only when the log has ground truth, or a sweep was asked for; the camera mount only when
    images were measured)."""

    READ = "read log + features"
    DEAD_RECKONING = "dead reckoning"
    GEO = "geo origin"
    CAMERA = "camera"
    TEXTURE = "texture"
    MATCH = "vision links"
    CALIBRATION = "noise calibration"
    BOUND_FLOWN = "crlb flown"
    SLAM = "slam"
    MOUNT = "camera mount"
    GROUND_TRUTH = "ground truth"
    COVERAGE = "coverage"
    REPLAN = "featureless + re-plan"
    BOUND_REPLANNED = "crlb re-planned"
    MOSAIC = "mosaic"
    SWEEP = "design sweep"
