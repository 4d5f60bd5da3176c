"""The mosaic lattice: pixel centres at ((c + 0.5) r, -(r + 0.5) r), north up, tiles of T px."""
from __future__ import annotations

import numpy as np
import pytest

from replay.mosaic.grid import MosaicGrid


def test_pixel_centres_and_inverse() -> None:
    g = MosaicGrid(0.02, 64)
    p2w = g.pixel_to_world()
    # Pixel (0, 0) is the one just east and south of the origin; row grows southwards.
    assert p2w @ [0, 0, 1] == pytest.approx([0.01, -0.01])
    assert p2w @ [3, 5, 1] == pytest.approx([0.07, -0.11])
    assert p2w @ [-1, -1, 1] == pytest.approx([-0.01, 0.01])
    w2p = g.world_to_pixel()
    pts = np.array([[0.07, -0.11, 1.0], [-1.234, 5.678, 1.0]])
    back = pts @ w2p.T
    assert np.hstack([back, np.ones((2, 1))]) @ p2w.T == pytest.approx(pts[:, :2])


def test_tile_range() -> None:
    g = MosaicGrid(0.01, 100)
    cols, rows = g.tile_range(-1, 0, 99, 250)
    assert list(cols) == [-1, 0] and list(rows) == [0, 1, 2]
    cols, rows = g.tile_range(0, 0, 99, 99)
    assert list(cols) == [0] and list(rows) == [0]


def test_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="resolution"):
        MosaicGrid(0.0)
    with pytest.raises(ValueError, match="tile"):
        MosaicGrid(0.01, 8)
