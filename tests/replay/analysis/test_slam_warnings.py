"""What the SLAM stage warns from the solve's own figures: the odometry pulled off by the camera
links (against the chi-square quantile, computed here with scipy.stats), and SLAM worse than
dead reckoning against ground truth, with the reason the figures give."""
from __future__ import annotations

import numpy as np
from scipy import stats

from crlb.consistency import Consistency
from crlb.slam import SlamSolution
from replay.analysis.results import SlamEstimate
from replay.analysis.stages import ODOMETRY_PULL_P, odometry_pull, slam_warnings, worse_than_dead_reckoning


def solution(odometry_chi2: float, rows: int = 398, cost: float = 500.0, dof: int = 1000,
             outliers: int = 0, damping: float = 0.0, gauges: tuple[int, ...] = ()) -> SlamSolution:
    k = 200
    return SlamSolution(states=np.zeros((10, 3)), success=True, status=1, message="ok", iterations=5,
                        function_evaluations=6, cost=cost, dof=dof, time_s=0.1, cpu_s=0.1, rounds=2,
                        factorisations=2, camera_residual=np.zeros((k, 2)), outliers=np.arange(outliers),
                        gate_sigma=3.0, robust=True, damping=damping, gauges=np.array(gauges, dtype=np.int64),
                        odometry_chi2=odometry_chi2, odometry_rows=rows)


def consistency(rms: float) -> Consistency:
    e = np.full((5, 2), rms / np.sqrt(2))
    return Consistency(e, np.linalg.norm(e, axis=1), np.ones(5), np.ones(5, bool), 1.0, 1.0, rms, rms, 1.0)


def test_odometry_pull_at_the_chi_square_quantile() -> None:
    limit = stats.chi2.isf(ODOMETRY_PULL_P, 398)
    assert odometry_pull(solution(0.999 * limit)) is None
    warning = odometry_pull(solution(1.001 * limit))
    assert warning is not None and "pull the estimate against the DVL" in warning and f"{limit:.0f}" in warning


def test_slam_worse_than_dead_reckoning_says_why() -> None:
    pulled = SlamEstimate(solution(2000.0), np.zeros((200, 2), np.int64), np.zeros(10), "body", 1.0)
    assert worse_than_dead_reckoning(consistency(0.05), consistency(0.07), pulled) == ()
    (warning,) = worse_than_dead_reckoning(consistency(0.084), consistency(0.073), pulled)
    assert "0.084 m against 0.073 m" in warning and "pull against the DVL" in warning
    noisy = SlamEstimate(solution(300.0, cost=2000.0), np.zeros((200, 2), np.int64), np.zeros(10), "body", 1.0)
    (warning,) = worse_than_dead_reckoning(consistency(0.084), consistency(0.073), noisy)
    assert "scatter 2.00 times their sigma" in warning and "DVL" not in warning
    fits = SlamEstimate(solution(300.0), np.zeros((200, 2), np.int64), np.zeros(10), "body", 1.0)
    (warning,) = worse_than_dead_reckoning(consistency(0.084), consistency(0.073), fits)
    assert "fit the model" in warning


def test_damping_and_gauges_are_warned_about() -> None:
    warnings = slam_warnings(solution(300.0, damping=1e-8, gauges=(24, 25)), 200, 1.0)
    assert any("damped as Levenberg-Marquardt does" in w and "1e-08" in w for w in warnings)
    assert any("1 part(s)" in w and "[8]" in w for w in warnings)
    assert slam_warnings(solution(300.0), 200, 1.0) == []
