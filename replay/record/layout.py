"""The layout of a survey-replay recording (docs/recording.md): entity paths, timelines,
colours and the default blueprint. The one place that knows where things go in Rerun.

World coordinates are local ENU metres (x east, y north).
"""
from __future__ import annotations

from typing import Any

APP_ID = "survey-replay"

# Timelines: the node (image) index, and absolute log time.
NODE_TIMELINE = "node"
TIME_TIMELINE = "time"

# Entities.
WORLD = "world"
IMAGE = "camera/image"
IMAGE_NOTE = "camera/note"
KEYPOINTS = "camera/image/keypoints"
FLOWN = "world/flown"
FLOWN_PATH = f"{FLOWN}/path"
FLOWN_NODES = f"{FLOWN}/nodes"
VEHICLE = f"{FLOWN}/vehicle"
MEASURED_LINKS = f"{FLOWN}/links/measured"
FLOWN_PREDICTED_LINKS = f"{FLOWN}/links/predicted"
FLOWN_ELLIPSES = f"{FLOWN}/ellipses"
REPLANNED = "world/replanned"
REPLANNED_PATH = f"{REPLANNED}/path"
REPLANNED_NODES = f"{REPLANNED}/nodes"
REPLANNED_ADDED = f"{REPLANNED}/added"
REPLANNED_REMOVED = f"{REPLANNED}/removed"
REPLANNED_LINKS = f"{REPLANNED}/links/predicted"
REPLANNED_ELLIPSES = f"{REPLANNED}/ellipses"
FEATURELESS = "world/featureless"
FEATURELESS_FOOTPRINTS = f"{FEATURELESS}/footprints"
#: Coverage holidays (replay.coverage): seabed inside the planned area that no image covers.
HOLIDAYS = "world/holidays"
HOLIDAY_RGBA = (255, 150, 0, 255)
MOSAIC = "world/mosaic"
SLAM = "world/slam"
SLAM_PATH = f"{SLAM}/path"
SLAM_OUTLIERS = f"{SLAM}/outliers"
TRUTH = "world/truth"
TRUTH_PATH = f"{TRUTH}/path"
STD_PLOTS = "plots/std"
STD_FLOWN = f"{STD_PLOTS}/flown"
STD_FLOWN_PREDICTED = f"{STD_PLOTS}/flown_predicted"
STD_FLOWN_PAPER = f"{STD_PLOTS}/flown_paper"
STD_REPLANNED = f"{STD_PLOTS}/replanned"
DENSITY_PLOT = "plots/feature_density"
ERROR_PLOTS = "plots/error"
ERROR_DR = f"{ERROR_PLOTS}/dead_reckoning"
ERROR_SLAM = f"{ERROR_PLOTS}/slam"
ERROR_BOUND = f"{ERROR_PLOTS}/crlb"
NEES_PLOTS = "plots/nees"
NEES_SLAM = f"{NEES_PLOTS}/slam"
NEES_95 = f"{NEES_PLOTS}/ellipse_95"
REPORT = "report"

# Colours (RGBA).
PATH_FLOWN = (200, 200, 200, 255)
PATH_REPLANNED = (255, 170, 60, 255)
VEHICLE_RGBA = (255, 160, 0, 255)
KEYPOINT_RGBA = (60, 255, 120, 255)
MEASURED_RGBA = (40, 120, 255, 160)
PREDICTED_RGBA = (160, 160, 160, 60)
REPLANNED_LINK_RGBA = (255, 170, 60, 60)
ADDED_RGBA = (255, 120, 0, 255)
REMOVED_RGBA = (120, 120, 120, 255)
FEATURELESS_RGBA = (230, 40, 40, 255)
FOOTPRINT_RGBA = (230, 60, 60, 200)
STD_FLOWN_RGB = (40, 120, 255)
STD_PREDICTED_RGB = (150, 150, 150)
STD_FLOWN_PAPER_RGB = (150, 60, 200)
STD_REPLANNED_RGB = (255, 140, 0)
DENSITY_RGB = (60, 170, 90)
PATH_SLAM = (40, 200, 255, 255)
PATH_TRUTH = (110, 230, 110, 255)
OUTLIER_RGBA = (255, 40, 200, 230)
ERROR_DR_RGB = (150, 150, 150)
ERROR_SLAM_RGB = (40, 200, 255)
ERROR_BOUND_RGB = (230, 120, 0)
NEES_RGB = (40, 200, 255)
NEES_95_RGB = (230, 60, 60)


def blueprint() -> Any:
    """Flown and re-planned maps stacked on the left, over the seabed mosaic. The maps' space is
    the root, so that the `world` entity's transform (a mirror of y: 2-D views draw +y down)
    applies and north is up (the featureless regions on both; the flown view also holds the
    SLAM path and the ground truth, and hides the predicted links until asked, so the measured
    ones stand out); camera image, per-node std, position error against the bound, NEES,
    feature density and the report on the right."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="/", name="flown (ENU, m, north up)",
                                  contents=[f"+ /{MOSAIC}/**", f"+ /{FLOWN}/**", f"+ /{FEATURELESS}/**",
                                            f"+ /{SLAM}/**", f"+ /{TRUTH}/**", f"+ /{HOLIDAYS}"],
                                  overrides={FLOWN_PREDICTED_LINKS: rrb.EntityBehavior(visible=False)}),
                rrb.Spatial2DView(origin="/", name="re-planned (ENU, m, north up)",
                                  contents=[f"+ /{MOSAIC}/**", f"+ /{REPLANNED}/**", f"+ /{FEATURELESS}",
                                            f"+ /{HOLIDAYS}"]),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera", name="camera image"),
                rrb.TimeSeriesView(origin=STD_PLOTS, name="CRLB std per node (m)"),
                rrb.TimeSeriesView(origin=ERROR_PLOTS, name="position error vs CRLB (m, ground truth)"),
                rrb.TimeSeriesView(origin=NEES_PLOTS, name="SLAM NEES (95 % ellipse: 5.99)"),
                rrb.TimeSeriesView(origin=DENSITY_PLOT, name="feature density"),
                rrb.TextDocumentView(origin=REPORT, name="report"),
                row_shares=[3, 2, 2, 1, 1, 2],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
