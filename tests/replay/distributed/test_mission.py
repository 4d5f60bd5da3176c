"""One mission on an in-process LocalCluster: its images read, decoded, turned into features
and matched on the workers, against the single-process run of the same log: the same links,
the same bounds to 1e-12, the same report and files apart from the timings."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from replay import AnalysisConfig, OutputConfig, analyse, cli
from replay.distributed.mission import ClusterStages, DistributedFeatures
from replay.record.budget import ImageBudget

from mission_logs import small_mission, without_timings

pytestmark = pytest.mark.e2e

BUDGET = 12        # of 36 images: the first 12, then every 2nd and the featureless-looking ones


def _report(outcome) -> dict:
    """The report without what differs by design: timings, the output paths (the two runs
    write to two directories), and so the output directory in the provenance."""
    r = json.loads(json.dumps(outcome.report, default=str))
    r = without_timings(r)
    r.pop("outputs")
    assert r["provenance"]["configuration"]["outputs"].pop("out_dir") == str(outcome.paths.report.parent)
    return r


@pytest.fixture(scope="module", params=["mcap", "ros1"])
def runs(request, tmp_path_factory, client):
    d = tmp_path_factory.mktemp(request.param)
    log = small_mission(d / ("m.mcap" if request.param == "mcap" else "m.bag"))
    config = AnalysisConfig(log=log)
    local = analyse(config, OutputConfig(out_dir=d / "local", quiet=True, rrd_images=BUDGET))
    stages = ClusterStages(client, ImageBudget(BUDGET))
    dist = analyse(config, OutputConfig(out_dir=d / "dask", quiet=True, rrd_images=BUDGET),
                   stages=stages.stages())
    return local, dist, stages, d


def test_read_ran_on_the_workers(runs):
    local, dist, stages, _ = runs
    assert not stages.local_read
    assert isinstance(dist.analysis.log.features, DistributedFeatures)
    assert isinstance(dist.analysis.texture.features.store, DistributedFeatures)
    assert len(dist.analysis.log.features.slices) == 0       # released when the analysis closed


def test_same_links_bounds_and_report(runs):
    local, dist, _, _ = runs
    a, b = local.analysis, dist.analysis
    assert a.links.n_links > 10
    assert np.array_equal(a.links.candidates, b.links.candidates)
    assert np.array_equal(a.links.candidate_inliers, b.links.candidate_inliers)
    assert np.array_equal(a.links.links, b.links.links)
    for name in ("inliers", "overlap", "gamma", "rel_heading", "offset_m", "sigma"):
        assert np.array_equal(getattr(a.links, name), getattr(b.links, name)), name
    for ea, eb in ((a.bounds.measured, b.bounds.measured), (a.bounds.predicted, b.bounds.predicted),
                   (a.replanned_bounds.evaluation, b.replanned_bounds.evaluation)):
        np.testing.assert_allclose(eb.std_m, ea.std_m, rtol=0, atol=1e-12)
    assert np.array_equal(a.texture.density, b.texture.density)
    assert np.array_equal(a.texture.featureless, b.texture.featureless) and a.texture.featureless.any()
    assert np.array_equal(a.log.survey.image_t, b.log.survey.image_t)
    assert a.log.survey.warnings == b.log.survey.warnings
    assert _report(local) == _report(dist)
    rec = dist.report["recording"]
    assert 0 < rec["images_logged"] < rec["images"] == 36       # some images kept, some not, as locally


def test_same_files_apart_from_timings(runs):
    local, dist, _, d = runs
    for p in sorted((d / "local").iterdir()):
        if p.suffix in (".rrd", ".json"):
            continue
        assert p.read_bytes() == (d / "dask" / p.name).read_bytes(), p.name


def test_features_fetched_from_the_workers_equal_the_local_store(client, tmp_path):
    log = small_mission(tmp_path / "m.mcap", nodes=20)
    stages = ClusterStages(client, ImageBudget(0), record=False)
    from replay.analysis import stages as S
    from replay.analysis.observers import Observer
    from replay.logs.logfile import open_log

    config = AnalysisConfig(log=log)
    with open_log(log) as f:
        local = S.read_log(f, config, Observer())
    with open_log(log) as f:
        dist = stages.read_log(f, config, Observer())
    try:
        assert np.array_equal(local.features.ok, dist.features.ok)
        assert np.array_equal(local.features.density, dist.features.density)
        for i in (0, 7, 19):
            fa, fb = local.features[i], dist.features[i]
            assert fa.size == fb.size and fa.original_size == fb.original_size and fa.density == fb.density
            for name in ("keypoints", "descriptors", "octaves", "responses"):
                assert np.array_equal(getattr(fa, name), getattr(fb, name)), name
    finally:
        local.features.close()
        dist.features.close()


def test_a_log_without_index_is_read_on_the_driver(client, tmp_path):
    good = small_mission(tmp_path / "full.mcap", nodes=20)
    data = good.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.9)])           # the summary and the last chunks lost
    config = AnalysisConfig(log=cut, mosaic_resolution_m=None)
    local = analyse(config, OutputConfig(out_dir=tmp_path / "local", quiet=True, record=False))
    stages = ClusterStages(client, record=False)
    dist = analyse(config, OutputConfig(out_dir=tmp_path / "dask", quiet=True, record=False),
                   stages=stages.stages())
    assert stages.local_read
    assert _report(local) == _report(dist)
    assert any("no summary" in w or "truncated" in w for w in dist.report["warnings"])


def test_cli_scheduler(client, tmp_path, capfd):
    log = small_mission(tmp_path / "m.mcap", nodes=20)
    assert cli.main([str(log), "--scheduler", client.scheduler.address, "--out", str(tmp_path / "o"),
                     "--quiet", "--no-mosaic", "--no-png"]) == 0
    assert json.loads((tmp_path / "o" / "m.report.json").read_text())["flown"]["nodes"] == 20


def test_cli_scheduler_without_dask(monkeypatch, tmp_path, capfd):
    monkeypatch.setitem(sys.modules, "distributed", None)
    log = Path(tmp_path / "m.mcap")
    log.write_bytes(b"")
    assert cli.main([str(log), "--scheduler", "tcp://127.0.0.1:8786", "--quiet"]) == 2
    assert capfd.readouterr().err.strip() == ("survey-replay: error: --scheduler needs dask.distributed, which is "
                                              "not installed: pip install 'survey-replay[dask]'")
