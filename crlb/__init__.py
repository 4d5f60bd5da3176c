"""crlb: the Cramer-Rao lower bound of AUV survey pose graphs (numbers in, numbers out).

No file formats, images or viewers here: `replay` builds on this package, never the reverse.
"""
from .design import Budget, PlanResult, SweepResult, best_plan, evaluate_plan, pareto_front, sweep
from .fisher import fisher_blocks, fisher_information
from .geometry import arc_length, path_length, wrap_angle
from .graph import PoseGraph, planned_graph, predicted_camera_links, predicted_links
from .marginals import (
    SingularInformationError,
    UnboundedNodesError,
    dense_node_covariances,
    handed_block_covariances,
    node_block_covariances,
    node_covariances,
)
from .metrics import FOOTPRINT_AREA_DEFINITION, METRIC_DEFINITION, Evaluation, evaluate, footprint_union_area, xy_std
from .pattern import SurveyPattern, estimate_pattern
from .replan import Replan, replan
from .sensors import DEG, SensorModel, gamma_from_overlap, overlap_ratio
from .survey import PLAN_AREA_DEFINITION, boustrophedon, boustrophedon_waypoints, extend_boustrophedon, plan_area

__all__ = [
    "DEG", "Evaluation", "METRIC_DEFINITION", "PoseGraph", "SensorModel", "UnboundedNodesError",
    "evaluate", "fisher_information", "gamma_from_overlap", "node_covariances", "overlap_ratio",
    "planned_graph", "predicted_camera_links", "predicted_links", "xy_std",
    # geometry (crlb.geometry)
    "arc_length", "path_length", "wrap_angle",
    # marginals and metrics (crlb.marginals, crlb.metrics)
    "FOOTPRINT_AREA_DEFINITION", "SingularInformationError", "dense_node_covariances", "footprint_union_area",
    "fisher_blocks", "handed_block_covariances", "node_block_covariances",
    # survey design (crlb.survey, crlb.design)
    "PLAN_AREA_DEFINITION", "PlanResult", "SweepResult", "best_plan", "boustrophedon", "boustrophedon_waypoints",
    "evaluate_plan", "extend_boustrophedon", "pareto_front", "plan_area", "sweep",
    # endurance budgets (crlb.design)
    "Budget",
    # re-planning (crlb.pattern, crlb.replan)
    "Replan", "SurveyPattern", "estimate_pattern", "replan",
]
