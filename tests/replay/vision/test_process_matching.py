"""Pairs matched in worker processes (replay.vision.process_matching) against the same pairs
matched in this thread: a simulated mission's features in a FeatureStore, the processes
reading them through its snapshot. The links and every per-link number must be identical."""
from __future__ import annotations

import re

import numpy as np
import pytest

import replay.vision.matching as matching
import replay.vision.process_matching as pm
from crlb.sensors import SensorModel
from replay.logs.logfile import read_survey
from replay.navigation import dead_reckon
from replay.sim.mission import MissionConfig
from replay.sim.writers import write_mission
from replay.vision import FeatureExtractor, StreamingExtractor, measure_links
from replay.vision.store import FeatureStore, FeatureView, StoreSnapshot

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    cfg = MissionConfig(nodes=60, d=0.3, h=0.5, line_length=3.0, image_size=(320, 240), seed=2,
                        featureless=((1.0, 0.2, 2.0, 0.8),))
    path = tmp_path_factory.mktemp("pm") / "mission.mcap"
    write_mission(cfg, path)
    store = FeatureStore()
    with StreamingExtractor(FeatureExtractor(), workers=2, store=store) as sink:
        log = read_survey(str(path), image_sink=lambda i, t, img: sink.submit(i, img))
        sink.results(len(log.image_t))
    model = SensorModel(fov=cfg.fov, scene_depth=cfg.scene_depth)
    traj = dead_reckon(log, model)
    yield FeatureView(store, np.asarray(traj.image_index)), traj.graph.states, model
    store.close()


def test_a_reader_of_the_snapshot_sees_the_same_features(mission):
    view, _, _ = mission
    reader = FeatureStore.reader(view.store.snapshot())
    try:
        for i in range(0, len(view.store), 7):
            a, b = view.store[i], reader[i]
            assert a.ok == b.ok and a.size == b.size and a.density == b.density
            np.testing.assert_array_equal(a.keypoints, b.keypoints)
            np.testing.assert_array_equal(a.descriptors, b.descriptors)
    finally:
        reader.close()


def recording(monkeypatch) -> list:
    """The (mode, workers) of every map measure_links runs."""
    calls = []
    real = matching.ordered_map

    def counted(fn, tasks, mode, workers, **options):
        calls.append((mode, workers))
        return real(fn, tasks, mode, workers, **options)

    monkeypatch.setattr(matching, "ordered_map", counted)
    return calls


def test_processes_give_the_links_of_one_thread(mission, monkeypatch):
    view, states, model = mission
    one = measure_links(view, states, model, workers=1)
    monkeypatch.setattr(pm, "MIN_PAIRS", 0)
    monkeypatch.setattr(pm, "CHUNK_PAIRS", 16)          # many chunks, both processes busy
    calls = recording(monkeypatch)
    seen = []
    two = measure_links(view, states, model, workers=1, processes=2,
                        progress=lambda done, total: seen.append((done, total)))
    assert calls == [("spawn", 2)]                        # the processes did the matching
    assert not two.warnings
    assert len(one.candidates) > 100 and len(one.links) > 20
    assert seen[-1] == (len(one.candidates), len(one.candidates))
    assert [done for done, _ in seen[:-1]] == list(range(16, len(one.candidates), 16))
    for name in ("links", "inliers", "matches", "overlap", "gamma", "rel_heading", "bearing_body",
                 "offset_m", "scale", "sigma", "rotation_sigma", "candidates", "candidate_inliers"):
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name), err_msg=name)


def test_threads_give_the_links_of_one_thread(mission, monkeypatch):
    view, states, model = mission
    one = measure_links(view, states, model, workers=1)
    calls = recording(monkeypatch)
    two = measure_links(view, states, model, workers=2)
    assert calls == [("thread", 2)] and not two.warnings
    for name in ("links", "inliers", "matches", "overlap", "rel_heading", "offset_m", "candidate_inliers"):
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name), err_msg=name)


def test_a_list_of_features_stays_in_this_process(mission):
    view, _, _ = mission
    assert pm.snapshot_of(list(view)) is None and pm.snapshot_of(view) is not None


def test_a_pool_that_breaks_leaves_the_rest_to_this_process(mission, monkeypatch):
    """Every child's initializer fails (the spill file is gone): the pool breaks before any
    pair is matched, and this process matches them all, with a warning saying so."""
    view, states, model = mission
    one = measure_links(view, states, model, workers=1)
    snap = view.store.snapshot()
    gone = StoreSnapshot("/nonexistent/spill", snap.offset, snap.count, snap.size, snap.density,
                            snap.ok, snap.extras)
    monkeypatch.setattr(pm, "MIN_PAIRS", 0)
    monkeypatch.setattr(pm, "snapshot_of", lambda features: (gone, view.image_index))
    two = measure_links(view, states, model, workers=1, processes=2)
    assert len(two.warnings) == 1 and "the 2 worker processes stopped after 0 of" in two.warnings[0]
    assert "BrokenProcessPool" in two.warnings[0]
    assert not one.warnings
    for name in ("links", "inliers", "sigma", "candidate_inliers"):
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name), err_msg=name)


def test_a_pool_that_hangs_leaves_the_rest_to_this_process(mission, monkeypatch):
    """The workers are stopped (SIGSTOP: alive, never answering) once the first chunk is back:
    the next chunk times out, the workers are killed, and this process matches the rest, with
    the same links as one thread and a warning saying so. (The first chunk may take the
    workers' start-up on top of the timeout: crlb.parallel.START_S.)"""
    import multiprocessing
    import os
    import signal

    view, states, model = mission
    one = measure_links(view, states, model, workers=1)
    monkeypatch.setattr(pm, "MIN_PAIRS", 0)
    monkeypatch.setattr(pm, "CHUNK_PAIRS", 16)
    monkeypatch.setattr(pm, "CHUNK_TIMEOUT_S", 1.0)
    stopped = []
    real = matching.ordered_map

    def stalled(*args, **kwargs):
        for k, item in enumerate(real(*args, **kwargs)):
            if k == 0:                       # the workers have started: stop them
                for child in multiprocessing.active_children():
                    assert child.pid is not None
                    os.kill(child.pid, signal.SIGSTOP)
                    stopped.append(child)
            yield item

    monkeypatch.setattr(matching, "ordered_map", stalled)
    two = measure_links(view, states, model, workers=1, processes=2)
    assert stopped
    assert len(two.warnings) == 1 and "no result in 1 s: a worker hangs" in two.warnings[0]
    found = re.search(r"stopped after (\d+) of (\d+) pairs", two.warnings[0])
    assert found is not None, two.warnings[0]
    done = int(found.group(1))
    assert 16 <= done < len(one.candidates) and done % 16 == 0
    for child in stopped:
        child.join(timeout=5)
        assert not child.is_alive()
    for name in ("links", "inliers", "sigma", "candidate_inliers"):
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name), err_msg=name)
