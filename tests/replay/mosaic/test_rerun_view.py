"""The mosaic in Rerun: each logged tile, read back as the viewer interprets it (image pixel
(u, v) covers [u, u + 1] x [v, v + 1] scaled and moved by its Transform3D; a mesh texel by
its texture coordinates), puts the seabed where the picture's world file says; a real
recording verifies."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import rerun as rr

from replay.mosaic import build_mosaic, footprint_polygons
from replay.mosaic.rerun_view import MOSAIC_DRAW_ORDER, log_footprints, log_mosaic

RERUN = Path(sys.executable).parent / "rerun"
FOV = math.radians(40)


class Capture:
    """Stands in for rerun.RecordingStream: keeps what is logged."""

    def __init__(self) -> None:
        self.logged: dict[str, tuple] = {}

    def log(self, path: str, *archetypes, static: bool = False) -> None:
        assert static
        self.logged[path] = archetypes


def blob_mosaic(tile_px: int = 64):
    """A mosaic of a few uniform images with one bright blob at a known ENU point."""
    frames = []
    for i, x in enumerate(np.arange(0.6, 2.0, 0.3)):
        frames.append((i, np.full((90, 120), 90, np.uint8), (x, -0.4, 0.1), 1.0))
    blob = np.full((90, 120), 90, np.uint8)
    blob[40:46, 70:76] = 250
    frames.append((9, blob, (1.4, -0.5, 0.3), 1.0))
    from replay.mosaic.placement import pixel_to_world
    where = pixel_to_world(72.5, 42.5, (1.4, -0.5, 0.3), 1.0, FOV, (120, 90))
    from replay.mosaic import MosaicParams
    return build_mosaic(frames, FOV, params=MosaicParams(resolution_m=0.005, tile_px=tile_px)), np.array(where)


def centroid(gray: np.ndarray) -> tuple[float, float]:
    rows, cols = np.nonzero(gray > 170)
    w = gray[rows, cols].astype(float) - 90
    return float(np.sum(cols * w) / w.sum()), float(np.sum(rows * w) / w.sum())


def test_image_tiles_place_the_seabed() -> None:
    m, blob = blob_mosaic()
    cap = Capture()
    n = log_mosaic(cap, m)
    assert n == len(cap.logged) >= 4
    found = []
    seen_area = 0.0
    for path, (tf, img) in cap.logged.items():
        assert path.startswith("world/mosaic/tile_")
        assert img.draw_order.as_arrow_array().to_pylist() == [MOSAIC_DRAW_ORDER]
        data = bytes(img.blob.as_arrow_array().to_pylist()[0])
        bgra = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        (tx, ty, tz), = tf.translation.as_arrow_array().to_pylist()
        (sx, sy, sz), = tf.scale.as_arrow_array().to_pylist()
        assert sx == sy == pytest.approx(0.005) and tz == 0
        seen_area += np.count_nonzero(bgra[:, :, 3]) * sx * sy
        if (bgra[:, :, 0] > 170).any():
            u, v = centroid(bgra[:, :, 0])
            found.append((tx + sx * (u + 0.5), ty + sy * (v + 0.5)))
    # The blob may straddle tiles (they overlap by one pixel); each piece is in the right place.
    assert found
    pic = m.picture()
    assert np.all(np.abs(np.array(found) - blob).max(axis=1) < 0.02)
    whole = np.array(pic.world.pixel_to_world(*centroid(pic.gray)))
    assert whole == pytest.approx(blob, abs=0.0015)
    # Alpha: tiles overlap by a row and a column only.
    assert seen_area == pytest.approx(np.count_nonzero(pic.alpha) * 0.005 ** 2, rel=0.1)


def test_single_tile_blob_position_is_exact() -> None:
    m, blob = blob_mosaic(tile_px=1024)
    cap = Capture()
    assert log_mosaic(cap, m) == 1
    (tf, img), = cap.logged.values()
    bgra = cv2.imdecode(np.frombuffer(bytes(img.blob.as_arrow_array().to_pylist()[0]), np.uint8), cv2.IMREAD_UNCHANGED)
    (tx, ty, _), = tf.translation.as_arrow_array().to_pylist()
    u, v = centroid(bgra[:, :, 0])
    assert (tx + 0.005 * (u + 0.5), ty + 0.005 * (v + 0.5)) == pytest.approx(tuple(blob), abs=0.0015)


def test_mesh_tiles_place_the_seabed() -> None:
    m, blob = blob_mosaic(tile_px=1024)
    cap = Capture()
    assert log_mosaic(cap, m, form="mesh", z_m=-0.01) == 1
    (mesh,), = cap.logged.values()
    verts = np.array(mesh.vertex_positions.as_arrow_array().to_pylist())
    tex = np.array(mesh.vertex_texcoords.as_arrow_array().to_pylist())
    assert verts[:, 2] == pytest.approx(-0.01)
    fmt, = mesh.albedo_texture_format.as_arrow_array().to_pylist()
    buf = np.array(mesh.albedo_texture_buffer.as_arrow_array().to_pylist()[0], np.uint8)
    rgba = buf.reshape(fmt["height"], fmt["width"], 4)
    u, v = centroid(rgba[:, :, 0])
    # Texture coordinate (0, 0) is the top-left texel's corner: texel centre (u + 0.5) / W.
    s, t = (u + 0.5) / fmt["width"], (v + 0.5) / fmt["height"]
    # Map (s, t) to the quad: vertices 0..3 carry texcoords (0,1), (1,1), (1,0), (0,0).
    assert tex.tolist() == [[0, 1], [1, 1], [1, 0], [0, 0]]
    x = verts[3, 0] + s * (verts[2, 0] - verts[3, 0])
    y = verts[3, 1] + t * (verts[0, 1] - verts[3, 1])
    assert (x, y) == pytest.approx(tuple(blob), abs=0.0015)


@pytest.mark.e2e
def test_recording_verifies(tmp_path: Path) -> None:
    m, _ = blob_mosaic()
    path = tmp_path / "m.rrd"
    rec = rr.RecordingStream("mosaic-test")
    rec.save(str(path))
    log_mosaic(rec, m)
    log_footprints(rec, "world/featureless_footprints",
                   footprint_polygons(np.array([[0.5, -0.4, 0.1], [np.nan, 0, 0]]), 1.0, FOV, (120, 90)))
    rec.flush()
    rec.disconnect()
    p = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "1 file verified" in p.stdout + p.stderr
    out = subprocess.run([str(RERUN), "rrd", "print", str(path)], capture_output=True, text=True, timeout=120).stdout
    assert "/world/mosaic/tile_" in out and "/world/featureless_footprints" in out


def test_nothing_seen_logs_nothing() -> None:
    m = build_mosaic([(0, None, (0, 0, 0), 1.0)], FOV)
    cap = Capture()
    assert log_mosaic(cap, m) == 0 and not cap.logged
    log_footprints(cap, "x", np.full((1, 4, 2), np.nan))
    assert not cap.logged
