"""Uncertainty and coverage metrics of a pose graph (paper §II.D, DESIGN.md §3)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fisher import fisher_information
from .graph import PoseGraph
from .marginals import node_covariances
from .sensors import SensorModel

METRIC_DEFINITION = ("std_m = sqrt(largest eigenvalue of the node's 2x2 xy covariance block of "
                     "J^-1): the 1-sigma semi-major axis, metres; max_std_m is its maximum over nodes. "
                     "det_std_m = det(S_xy)^(1/4), the paper's determinant reading.")


def xy_std(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-node (std_m, det_std_m) from (n, 3, 3) or (n, 2, 2) covariance blocks, metres."""
    S = np.asarray(cov)[:, :2, :2]
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    eig = np.linalg.eigvalsh(S)
    std = np.sqrt(np.maximum(eig[:, -1], 0.0))
    det = np.maximum(np.linalg.det(S), 0.0)
    return std, det ** 0.25


@dataclass
class Evaluation:
    """CRLB metrics of one pose graph.

    cov: (n, 3, 3) node covariance blocks; std_m, det_std_m: (n,) metres.
    """

    cov: np.ndarray
    std_m: np.ndarray
    det_std_m: np.ndarray

    @property
    def max_std_m(self) -> float:
        return float(self.std_m.max())

    @property
    def mean_std_m(self) -> float:
        return float(self.std_m.mean())

    @property
    def max_det_std_m(self) -> float:
        return float(self.det_std_m.max())


def evaluate(graph: PoseGraph, model: SensorModel) -> Evaluation:
    """CRLB of `graph`: node covariances and the xy standard deviations."""
    cov = node_covariances(fisher_information(graph, model))
    std, det_std = xy_std(cov)
    return Evaluation(cov, std, det_std)
