"""replay.mosaic.quality_process: link scores from the worker process equal those of the meter
run in this process, bit for bit, also when the worker is killed at any point or cannot start."""
from __future__ import annotations

import multiprocessing
from multiprocessing.process import BaseProcess

import numpy as np
import pytest

from replay.mosaic import MosaicBuilder, MosaicParams, stage
from replay.mosaic import quality_process as qp
from replay.mosaic.quality import LinkQuality, score_links

from mosaic_helpers import RES, placed, small_mission

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def mission():
    cfg, plan, images, links = small_mission()
    images = list(images)
    images[7] = None                         # a node without an image: its links are not scored
    frames = list(placed(images, plan.img_pose, cfg))
    return frames, links, (cfg, plan, images)


def same(a: LinkQuality, b: LinkQuality) -> None:
    for name in ("links", "ncc", "null_sigma", "pixels", "reason"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def the_worker() -> BaseProcess:
    children = multiprocessing.active_children()
    assert len(children) == 1, children
    return children[0]


def test_worker_scores_equal_the_meter_here(mission, monkeypatch) -> None:
    frames, links, _ = mission
    monkeypatch.setattr(qp, "BATCH", 5)      # several batches, the last one partial
    meter = qp.MeterProcess(links, RES)
    for f in frames:
        meter.add(*f)
    q = meter.result()
    want = score_links(frames, links, RES)
    same(q, want)
    assert meter.warnings == [] and q.counts()["ok"] > 50


@pytest.mark.parametrize("kill_after", [4, 9, 17, 40, 59])
def test_a_killed_worker_is_taken_over_with_nothing_lost(mission, monkeypatch, kill_after) -> None:
    """The worker starts with the first batch (frames 0-3), so at frame 4 it is still starting."""
    frames, links, _ = mission
    monkeypatch.setattr(qp, "BATCH", 4)
    meter = qp.MeterProcess(links, RES)
    for k, f in enumerate(frames):
        if k == kill_after:
            worker = the_worker()
            worker.kill()
            worker.join()
        meter.add(*f)
    q = meter.result()
    same(q, score_links(frames, links, RES))
    assert len(meter.warnings) == 1 and "scored in the main process" in meter.warnings[0]


def test_a_worker_that_hangs_is_taken_over_with_nothing_lost(mission, monkeypatch) -> None:
    """The worker is stopped (SIGSTOP: alive, never answering) after a few batches: the
    unanswered batch times out, the worker is killed and the rest is scored here."""
    import os
    import signal

    frames, links, _ = mission
    monkeypatch.setattr(qp, "BATCH", 4)
    monkeypatch.setattr(qp, "ANSWER_TIMEOUT_S", 0.5)     # the first answer may take the start on top
    meter = qp.MeterProcess(links, RES)
    for k, f in enumerate(frames):
        if k == 21:                          # the worker has answered four batches
            proc = the_worker()
            assert proc.pid is not None
            os.kill(proc.pid, signal.SIGSTOP)
        meter.add(*f)
    q = meter.result()
    same(q, score_links(frames, links, RES))
    assert len(meter.warnings) == 1 and "process hangs" in meter.warnings[0]
    assert not proc.is_alive()


def test_a_worker_that_cannot_start(mission, monkeypatch) -> None:
    frames, links, _ = mission

    def refuse(method: str):
        raise OSError("no processes here")

    monkeypatch.setattr(multiprocessing, "get_context", refuse)
    meter = qp.MeterProcess(links, RES)
    for f in frames:
        meter.add(*f)
    same(meter.result(), score_links(frames, links, RES))
    assert "could not start" in meter.warnings[0]


def test_the_stage_scores_apart_from_min_links_up_with_the_same_result(mission, monkeypatch) -> None:
    _, links, (cfg, plan, images) = mission
    frames = [(i, img, plan.img_pose[i], cfg.scene_depth) for i, img in enumerate(images)]
    params = MosaicParams(resolution_m=RES)
    monkeypatch.setattr(stage, "MIN_LINKS", len(links))
    started = []

    class Counted(qp.MeterProcess):
        def __init__(self, *args) -> None:
            started.append(1)
            super().__init__(*args)

    monkeypatch.setattr(stage, "MeterProcess", Counted)
    with stage.build_mosaic(frames, cfg.fov, links=links, params=params) as apart:
        assert started and apart.warnings == ()
        with stage.build_mosaic(frames, cfg.fov, links=links[:-1], params=params) as below:
            assert len(started) == 1                  # one link fewer than MIN_LINKS: scored here
        assert apart.quality is not None and below.quality is not None
        same(apart.quality, score_links(list(placed(images, plan.img_pose, cfg)), links, RES))
        assert below.quality.n_scored > 0


def test_abort_ends_the_worker(mission, monkeypatch) -> None:
    _, links, (cfg, _, _) = mission
    monkeypatch.setattr(stage, "MIN_LINKS", 0)
    monkeypatch.setattr(qp, "BATCH", 1)
    b = MosaicBuilder(cfg.fov, links=links, params=MosaicParams(resolution_m=RES))
    assert isinstance(b.meter, qp.MeterProcess)
    b.meter.add(0, None, None)               # the worker starts with the first batch
    proc = the_worker()
    b.abort()
    assert not proc.is_alive() and not multiprocessing.active_children()
