"""The assembled picture and its world file: pixel centres map to the right ENU metres (checked
through the files, read back by OpenCV, against the placement geometry), reduction to a pixel
cap keeps the georeferencing, files are written atomically."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from replay.mosaic.canvas import MosaicCanvas
from replay.mosaic.export import WorldFile, assemble, reduction_factor, world_file_path, write_picture
from replay.mosaic.grid import MosaicGrid
from replay.mosaic.placement import image_to_world, pixel_to_world

FOV = math.radians(40)


def dotted_image(w: int = 160, h: int = 120) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """Mid-grey image with three bright 4 x 4 squares; their centres (u, v) in image pixels."""
    img = np.full((h, w), 100, np.uint8)
    centres = []
    for u0, v0 in ((30, 20), (100, 40), (60, 90)):
        img[v0:v0 + 4, u0:u0 + 4] = 250
        centres.append((u0 + 1.5, v0 + 1.5))
    return img, centres


def read_back(png, pgw) -> tuple[np.ndarray, np.ndarray, WorldFile]:
    la = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    assert la is not None
    if la.ndim == 3 and la.shape[2] == 4:        # OpenCV expands grey + alpha to BGRA
        gray, alpha = la[:, :, 0], la[:, :, 3]
    else:
        gray, alpha = la[:, :, 0], la[:, :, 1]
    return gray, alpha, WorldFile.parse(pgw.read_text())


def bright_centroids(gray: np.ndarray) -> np.ndarray:
    """Intensity-weighted centroids (col, row) of the bright blobs, sorted by column."""
    mask = (gray > 175).astype(np.uint8)
    n, labels = cv2.connectedComponents(mask)
    out = []
    for k in range(1, n):
        rows, cols = np.nonzero(labels == k)
        wgt = gray[rows, cols].astype(float) - 100
        out.append((np.sum(cols * wgt) / wgt.sum(), np.sum(rows * wgt) / wgt.sum()))
    return np.array(sorted(out))


@pytest.mark.parametrize("max_pixels, want_k", [(10 ** 7, 1), (15_000, 2)])
def test_world_file_maps_pixels_to_enu(tmp_path, max_pixels: int, want_k: int) -> None:
    pose, depth = (3.2, -1.7, 0.6), 1.0
    img, centres = dotted_image()
    grid = MosaicGrid(0.004, 64)
    c = MosaicCanvas(grid)
    c.add(img, image_to_world(pose, depth, FOV, img.shape[::-1]))
    pic = assemble(c.store, grid, c.bbox, max_pixels=max_pixels)
    assert pic is not None and pic.reduction == want_k
    png, pgw = write_picture(tmp_path / "LOG.mosaic.png", pic)
    assert pgw == tmp_path / "LOG.mosaic.pgw" == world_file_path(png)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["LOG.mosaic.pgw", "LOG.mosaic.png"]
    lines = pgw.read_text().split()
    assert len(lines) == 6 and float(lines[1]) == 0 and float(lines[2]) == 0
    assert float(lines[0]) == pytest.approx(0.004 * want_k) and float(lines[3]) == pytest.approx(-0.004 * want_k)
    gray, alpha, world = read_back(png, pgw)
    np.testing.assert_array_equal(gray, pic.gray)
    np.testing.assert_array_equal(alpha, pic.alpha)
    found = bright_centroids(gray)
    assert len(found) == 3
    # World file: x = A col + C, y = E row + F, applied by hand to the lines of the file.
    a_, _, _, e_, c_, f_ = (float(v) for v in lines)
    got = np.column_stack([a_ * found[:, 0] + c_, e_ * found[:, 1] + f_])
    cu, cv = np.array(centres).T
    want = np.column_stack(pixel_to_world(cu, cv, pose, depth, FOV, img.shape[::-1]))
    want = want[np.argsort(want[:, 0])]
    # Blobs 4 image px (2.9 mm at 1 m altitude) wide; the centroid of a resampled blob is
    # exact to a small fraction of a mosaic pixel.
    assert np.abs(got - want).max() < 0.25 * 0.004 * want_k
    assert world.pixel_to_world(*found.T)[0] == pytest.approx(got[:, 0])


def test_reduction_is_a_weighted_block_mean() -> None:
    grid = MosaicGrid(0.01, 16)
    c = MosaicCanvas(grid)
    tile = c.store.get((0, 0))
    tile[0, 0:2, 0:2] = [[10, 20], [30, 200]]
    tile[1, 0:2, 0:2] = [[255, 255], [255, 0]]      # the 200 was never seen
    c.bbox = (0, 0, 2, 2)
    pic = assemble(c.store, grid, c.bbox, max_pixels=1)
    assert pic is not None and pic.reduction == 2 and pic.gray.shape == (1, 1)
    assert pic.gray[0, 0] == 20 and pic.alpha[0, 0] == round(3 * 255 / 4)
    assert pic.world.x_top_left_m == pytest.approx(0.01) and pic.world.y_top_left_m == pytest.approx(-0.01)


def test_reduction_factor() -> None:
    assert reduction_factor(100, 100, 512, 10_000) == 1
    assert reduction_factor(101, 100, 512, 10_000) == 2
    assert reduction_factor(4000, 4000, 512, 1_000_000) == 4
    with pytest.raises(ValueError, match="coarser"):
        reduction_factor(10 ** 6, 10 ** 6, 48, 100)


def test_world_file_text_round_trip() -> None:
    w = WorldFile(0.015, -1.2345, 6.789)
    assert WorldFile.parse(w.text()) == w
    col, row = w.world_to_pixel(*w.pixel_to_world(3.0, 7.0))
    assert (col, row) == pytest.approx((3.0, 7.0))
    left, right, bottom, top = w.extent(10, 20)
    assert (left, top) == pytest.approx((-1.2345 - 0.0075, 6.789 + 0.0075))
    assert (right - left, top - bottom) == pytest.approx((0.15, 0.3))


def test_unwritable_output_is_an_output_error(tmp_path) -> None:
    from replay.errors import OutputError

    grid = MosaicGrid(0.01, 16)
    c = MosaicCanvas(grid)
    c.add(np.full((20, 20), 9, np.uint8), image_to_world((0, 0, 0), 0.1, FOV, (20, 20)))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    pic = assemble(c.store, grid, c.bbox)
    assert pic is not None
    with pytest.raises(OutputError):
        write_picture(blocker / "LOG.mosaic.png", pic)
