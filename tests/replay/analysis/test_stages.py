"""Small pure pieces of the analysis stages, against hand-derived values."""
from __future__ import annotations

import numpy as np
import pytest

from replay.analysis.stages import visibility_scale


@pytest.mark.parametrize("std,spacing,expected", [(0.01, 0.3, 10.0), (0.001, 0.3, 100.0),
                                                  (0.02, 0.3, 5.0), (0.5, 0.3, 1.0)])
def test_visibility_scale_is_a_nice_number(std: float, spacing: float, expected: float) -> None:
    # raw = 0.35 * spacing / median std, rounded down to 1, 2 or 5 x 10^k (never below 1)
    assert visibility_scale(np.full(10, std), spacing) == expected
