"""crlb.graph: the predicted camera links against a brute-force search."""
from __future__ import annotations

import numpy as np

from crlb.graph import COINCIDENT_M, predicted_links


def test_predicted_links_are_every_close_pair_in_order() -> None:
    rng = np.random.default_rng(4)
    pos = rng.uniform(0, 6, (300, 2))
    pos[10] = pos[11]                                   # a coincident pair: no bearing, no link
    pos[20] = pos[21] + [1e-3, 0]                       # close, not coincident
    c = 0.9
    got = predicted_links(pos, c)
    i, j = np.triu_indices(len(pos), 1)
    d = np.linalg.norm(pos[j] - pos[i], axis=1)
    keep = (d < c) & (d >= COINCIDENT_M)
    np.testing.assert_array_equal(got, np.stack([i[keep], j[keep]], axis=1))   # triu order: row-major
    assert [10, 11] not in got.tolist() and [20, 21] in got.tolist()
    assert predicted_links(pos[:1], c).shape == (0, 2)


def test_camera_sigma_is_per_link_and_component() -> None:
    import pytest

    from crlb.graph import PoseGraph

    states = np.array([[0.0, 0, 0], [0.3, 0, 0], [0.6, 0, 0]])
    odo = (np.array([[0, 1], [1, 2]]), np.tile(np.eye(2) * 1e-4, (2, 1, 1)), np.full(3, 0.01))
    links = np.array([[0, 1], [0, 2], [1, 2]])
    one = PoseGraph(states, *odo, links, np.array([1e-3, 2e-3, 3e-3]))      # (k,): both components
    np.testing.assert_array_equal(one.camera_sigma, [[1e-3, 1e-3], [2e-3, 2e-3], [3e-3, 3e-3]])
    scalar = PoseGraph(states, *odo, links, np.array(5e-4))
    np.testing.assert_array_equal(scalar.camera_sigma, np.full((3, 2), 5e-4))
    both = PoseGraph(states, *odo, links, np.array([[1e-3, 4e-3], [2e-3, 5e-3], [3e-3, 6e-3]]))
    np.testing.assert_array_equal(both.bearing_sigma, [1e-3, 2e-3, 3e-3])
    np.testing.assert_array_equal(both.heading_sigma, [4e-3, 5e-3, 6e-3])
    kept = both.subgraph(np.array([True, False, True]))           # the link (0, 2) alone keeps its pair
    np.testing.assert_array_equal(kept.camera_sigma, [[2e-3, 5e-3]])
    for bad in (np.ones(2), np.ones((3, 3)), np.ones((2, 2)), np.ones((3, 2, 1))):
        with pytest.raises(ValueError, match="camera_sigma"):
            PoseGraph(states, *odo, links, bad)
