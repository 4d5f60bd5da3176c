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
