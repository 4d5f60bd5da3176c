"""Rerun recording: geometry helpers against hand derivations, and a recorded file
that `rerun rrd verify` accepts with the DESIGN.md §9 entities and timelines."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from replay.viz import Recorder, density_colors, ellipse_strips, encode_image, visibility_scale

RERUN = Path(sys.executable).parent / "rerun"


def test_ellipse_points_lie_on_the_scaled_one_sigma_contour() -> None:
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 2, 2))
    cov = A @ np.swapaxes(A, 1, 2) + 0.01 * np.eye(2)
    c = rng.normal(size=(5, 2))
    strips = ellipse_strips(c, cov, scale=3.0, samples=40)
    assert strips.shape == (5, 40, 2)
    for k in range(5):
        d = strips[k] - c[k]
        q = np.einsum("si,ij,sj->s", d, np.linalg.inv(cov[k]), d)   # Mahalanobis^2
        np.testing.assert_allclose(q, 9.0, rtol=1e-9)
        np.testing.assert_allclose(strips[k, 0], strips[k, -1])          # closed
    # extent along x of an axis-aligned ellipse is scale * sigma_x
    s = ellipse_strips(np.zeros((1, 2)), np.diag([0.04, 0.01])[None], 2.0, samples=101)
    assert s[0, :, 0].max() == pytest.approx(0.4) and s[0, :, 1].max() == pytest.approx(0.2, rel=1e-3)


@pytest.mark.parametrize("std,spacing,expected", [(0.01, 0.3, 10.0), (0.001, 0.3, 100.0),
                                                  (0.02, 0.3, 5.0), (0.5, 0.3, 1.0)])
def test_visibility_scale_is_a_nice_number(std: float, spacing: float, expected: float) -> None:
    # raw = 0.35 * spacing / median std, rounded down to 1, 2 or 5 x 10^k (never below 1)
    assert visibility_scale(np.full(10, std), spacing) == expected


def test_density_colors_and_featureless_red() -> None:
    rgba = density_colors(np.array([0.0, 0.5, 1.0, np.nan]), np.array([False, False, False, True]))
    assert rgba.shape == (4, 4) and rgba.dtype == np.uint8
    assert tuple(rgba[3]) == (230, 40, 40, 255)
    assert not np.array_equal(rgba[0], rgba[2])


def test_encode_image_downscales_and_roundtrips() -> None:
    img = (np.add.outer(np.arange(480), np.arange(640)) % 256).astype(np.uint8)
    data = encode_image(img)
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert back.shape == (240, 320)
    assert encode_image(np.zeros((0, 0), np.uint8)) is None


def _rrd_print(path: Path) -> str:
    p = subprocess.run([str(RERUN), "rrd", "print", "-vv", str(path)], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return p.stdout


def test_recording_verifies_and_has_the_layout(tmp_path: Path) -> None:
    path = tmp_path / "r.rrd"
    rec = Recorder(rrd_path=path)
    n = 12
    xy = np.column_stack([np.arange(n) * 0.3, np.zeros(n)])
    t_ns = 1_767_225_600_000_000_000 + np.arange(n) * 1_500_000_000
    for i in range(n):
        rec.image(i, int(t_ns[i]), np.full((48, 64), 10 * i, np.uint8))
    cov = np.tile(np.diag([1e-4, 4e-4]), (n, 1, 1))
    rec.trajectory("world/flown", xy, density=np.linspace(0, 1, n), featureless=np.arange(n) > 9)
    rec.vehicle(np.arange(n), t_ns, xy)
    rec.links("world/flown/links/measured", xy, np.array([[0, 1], [1, 2]]), (0, 0, 255, 255))
    rec.ellipses("world/flown/ellipses", xy, cov, np.full(n, 0.02), 5.0)
    rec.trajectory("world/replanned", xy + [0, 1])
    rec.regions([[0.5, -0.2, 1.5, 0.2]], ["r0"])
    rec.scalars("plots/std/flown", np.arange(n), np.full(n, 0.02), t_ns)
    from replay.vision import ImageFeatures

    kp = [ImageFeatures(np.array([[10.0, 5.0], [20.0, 30.0]], np.float32), np.zeros((2, 32), np.uint8),
                        (64, 48), (64, 48), 0.5, True), ImageFeatures.empty()]
    rec.keypoints(np.array([0, 1]), t_ns[:2], kp)
    rec.text("# report")
    assert not path.exists()                 # written under a temporary name until closed
    assert rec.close() == path
    p = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0 and "1 file verified" in p.stdout + p.stderr
    out = _rrd_print(path)
    for entity in ("/camera/image", "/camera/image/keypoints", "/world/flown/path", "/world/flown/nodes", "/world/flown/vehicle",
                   "/world/flown/links/measured", "/world/flown/ellipses", "/world/replanned/path",
                   "/world/featureless", "/plots/std/flown", "/report"):
        assert f"- {entity} -" in out, entity
    assert "index_name: node" in out and "index_name: time" in out
    assert [q.name for q in tmp_path.iterdir()] == ["r.rrd"]


def test_aborted_and_disabled_recorders_leave_nothing(tmp_path: Path) -> None:
    rec = Recorder(rrd_path=tmp_path / "x.rrd")
    rec.text("partial")
    assert rec.close(ok=False) is None
    assert list(tmp_path.iterdir()) == []
    off = Recorder()
    off.image(0, 0, np.zeros((8, 8), np.uint8))
    off.text("nothing")
    assert off.close() is None and not off.enabled


def test_connect_streams_live_and_still_saves(tmp_path: Path) -> None:
    import socket

    import rerun as rr

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = rr.RecordingStream("viewer-proxy")
    url = server.serve_grpc(grpc_port=port)
    rec = Recorder(rrd_path=tmp_path / "live.rrd", connect=url)
    rec.text("# live")
    rec.image(0, 0, np.zeros((32, 32), np.uint8))
    assert rec.close() == tmp_path / "live.rrd"
    assert rec.warnings == []
    server.disconnect()


def test_connect_without_viewer_fails_early(tmp_path: Path) -> None:
    import socket

    from replay.errors import OutputError

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]          # closed again: nothing listens there
    with pytest.raises(OutputError, match="no Rerun viewer"):
        Recorder(rrd_path=tmp_path / "x.rrd", connect=f"rerun+http://127.0.0.1:{port}/proxy")
    assert list(tmp_path.iterdir()) == []
