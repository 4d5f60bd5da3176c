"""Rerun recording: image thumbnails, the growing live link set, and the recording of a real
(simulated) run that `rerun rrd verify` accepts with the layout's entities and timelines
(docs/recording.md)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from replay.record import GrowingLinks, Recorder, encode_image

RERUN = Path(sys.executable).parent / "rerun"


def test_encode_image_downscales_and_roundtrips() -> None:
    img = (np.add.outer(np.arange(480), np.arange(640)) % 256).astype(np.uint8)
    data = encode_image(img)
    assert data is not None
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert back is not None and back.shape == (240, 320)
    assert encode_image(np.zeros((0, 0), np.uint8)) is None


def _rrd_print(path: Path) -> str:
    p = subprocess.run([str(RERUN), "rrd", "print", "-vv", str(path)], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return p.stdout


@pytest.fixture(scope="module")
def small_log(tmp_path_factory) -> Path:
    """A 40-image simulated mission (320x240) with a featureless patch."""
    from replay.cli import main

    path = tmp_path_factory.mktemp("rec") / "small.mcap"
    assert main(["simulate", str(path), "--nodes", "40", "--line-length", "3", "--h", "0.5", "--image-size", "320x240",
                 "--featureless", "1,-0.5,2,0.5", "--seed", "4", "--quiet"]) == 0
    return path


@pytest.mark.e2e
def test_recording_verifies_and_has_the_layout(tmp_path: Path, small_log: Path) -> None:
    from replay.analysis import AnalysisConfig, run_analysis
    from replay.logs.logfile import open_log

    path = tmp_path / "r.rrd"
    rec = Recorder.open(path)
    with open_log(small_log) as log:
        run_analysis(log, AnalysisConfig(log=small_log), rec)
    rec.report("# report")
    assert rec.images_logged == 40
    assert not path.exists()                 # written under a temporary name until closed
    assert rec.close() == path
    p = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0 and "1 file verified" in p.stdout + p.stderr
    out = _rrd_print(path)
    for entity in ("/camera/image", "/camera/image/keypoints", "/world/flown/path", "/world/flown/nodes",
                   "/world/flown/vehicle", "/world/flown/links/measured", "/world/flown/links/predicted",
                   "/world/flown/ellipses", "/world/replanned/path", "/world/replanned/nodes",
                   "/world/replanned/ellipses", "/world/featureless", "/plots/std/flown",
                   "/plots/std/flown_predicted", "/plots/std/flown_paper", "/plots/std/replanned",
                   "/plots/feature_density", "/report",
                   "/world/featureless/footprints"):
        assert f"- {entity} -" in out, entity
    assert "- /world/mosaic/tile_" in out
    assert "index_name: node" in out and "index_name: time" in out
    assert [q.name for q in tmp_path.iterdir()] == ["r.rrd"]


def test_aborted_and_disabled_recorders_leave_nothing(tmp_path: Path) -> None:
    rec = Recorder.open(tmp_path / "x.rrd")
    rec.report("partial")
    assert rec.close(ok=False) is None
    assert list(tmp_path.iterdir()) == []
    off = Recorder.open()
    off.image_read(0, 0, np.zeros((8, 8), np.uint8))
    off.report("nothing")
    assert off.close() is None and not off.enabled


def test_connect_streams_live_and_still_saves(tmp_path: Path) -> None:
    import socket

    import rerun as rr

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = rr.RecordingStream("viewer-proxy")
    url = server.serve_grpc(grpc_port=port)
    rec = Recorder.open(tmp_path / "live.rrd", connect=url)
    rec.report("# live")
    rec.image_read(0, 0, np.zeros((32, 32), np.uint8))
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
        Recorder.open(tmp_path / "x.rrd", connect=f"rerun+http://127.0.0.1:{port}/proxy")
    assert list(tmp_path.iterdir()) == []


def test_live_links_resend_the_growing_set_only_geometrically_often() -> None:
    """1,000 chunks of 3 links: the set is re-sent O(log n) times, each time whole."""
    import math

    sizes: list[int] = []
    live = GrowingLinks(lambda links: sizes.append(len(links)))
    for k in range(1000):
        live.add(np.array([[0, 1], [1, 2], [2, 3]]) + k % 5)
    assert sizes == sorted(sizes) and sizes[-1] <= 3000
    assert len(sizes) <= 1 + math.ceil(math.log(3000 / 32) / math.log(GrowingLinks.GROWTH))
    assert sum(sizes) <= 5 * 3000
