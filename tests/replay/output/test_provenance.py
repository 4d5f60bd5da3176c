"""Every report says what made it: the survey-replay version, the library versions (those
importlib.metadata and the loaded OpenCV report) and the configuration, which reads back into
the same configuration."""
from __future__ import annotations

import dataclasses
import json
import platform
from importlib import metadata
from pathlib import Path

import pytest

from replay import AnalysisConfig, CameraConfig, ModelConfig, OutputConfig, TopicSelection, analyse
from replay.cli import main
from replay.output import provenance as P

from log_fixtures import navigation_log, write_log


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("prov")
    log = write_log(d / "nav.mcap", "mcap", navigation_log(duration_s=6.0))
    config = AnalysisConfig(log=log, topics=TopicSelection(heading_units="rad"),
                            camera=CameraConfig(fov_deg=50.0, scene_depth_m=2.5),
                            model=ModelConfig(sigma_v_mps=0.03, gamma_exponent=1.5), featureless_threshold=0.2,
                            workers=1, mosaic_resolution_m=None, node_period_s=0.5, camera_frame="body")
    outputs = OutputConfig(out_dir=d / "out", record=False, png=False, quiet=True, rrd_images=7)
    outcome = analyse(config, outputs)
    return config, outputs, outcome, json.loads(Path(outcome.paths.report).read_text())


def test_versions_are_those_installed(run):
    prov = run[3]["provenance"]
    assert prov["tool"] == {"name": "survey-replay", "version": metadata.version("survey-replay")}
    assert prov["python"] == platform.python_version()
    libs = prov["libraries"]
    for lib, dist in (("numpy", "numpy"), ("scipy", "scipy"), ("rerun-sdk", "rerun-sdk"), ("pymetis", "pymetis"),
                      ("mcap", "mcap"), ("rosbags", "rosbags"), ("matplotlib", "matplotlib")):
        assert libs[lib] == metadata.version(dist), lib
    assert libs["faiss"] == metadata.version("faiss-cpu")
    import cv2

    assert libs["opencv"] == cv2.__version__
    assert set(libs) == {"numpy", "scipy", "opencv", "rerun-sdk", "faiss", "pymetis", "matplotlib", "mcap",
                         "rosbags"}


def test_configuration_reads_back_as_the_one_that_ran(run):
    config, outputs, outcome, report = run
    doc = report["provenance"]["configuration"]
    assert AnalysisConfig.from_dict(doc["analysis"]) == config
    assert OutputConfig.from_dict(doc["outputs"]) == outputs
    # Plain JSON, every field, paths as strings.
    assert doc["analysis"]["log"] == str(config.log) and doc["outputs"]["out_dir"] == str(outputs.out_dir)
    assert doc["analysis"]["camera"] == {"fov_deg": 50.0, "scene_depth_m": 2.5, "mount_yaw_deg": None}
    assert doc["analysis"]["topics"]["heading_units"] == "rad" and doc["analysis"]["camera_frame"] == "body"
    assert set(doc["outputs"]) == {f.name for f in dataclasses.fields(OutputConfig)}
    assert set(doc["analysis"]) == {f.name for f in dataclasses.fields(AnalysisConfig)}
    assert outcome.report["provenance"] == report["provenance"]
    # The report's other keys are the ones it always had.
    assert list(report)[-2:] == ["timings_s", "provenance"]


def test_a_field_this_version_lacks_is_named():
    from replay.errors import ConfigError

    with pytest.raises(ConfigError, match=r"camera\.fov \w"):
        AnalysisConfig.from_dict({"log": "m.mcap", "camera": {"fov": 40}})


def test_tool_version_without_metadata_is_the_package_version(monkeypatch):
    import replay

    def missing(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "version", missing)
    assert P.tool_version() == replay.__version__
    assert P.library_versions(["numpy", "faiss"]) == {"numpy": None, "faiss": None}


def test_design_json_records_its_options(tmp_path, capsys):
    js = tmp_path / "d.json"
    assert main(["design", "--nodes", "20", "--line-length", "2", "--d", "0.3:0.6:0.3", "--h", "0.4",
                 "--scene-depth", "1.2", "--mark", "A=0.3,0.4", "--quiet", "--json", str(js)]) == 0
    prov = json.loads(js.read_text())["provenance"]
    assert prov["tool"]["version"] == metadata.version("survey-replay")
    assert prov["libraries"] == {"numpy": metadata.version("numpy"), "scipy": metadata.version("scipy"),
                                 "pymetis": metadata.version("pymetis"),
                                 "matplotlib": metadata.version("matplotlib")}
    opts = prov["configuration"]
    assert opts["nodes"] == 20 and opts["scene_depth"] == 1.2 and opts["d"] == [0.3, 0.6] and opts["h"] == [0.4]
    assert opts["mark"] == [["A", 0.3, 0.4]] and opts["json"] == str(js)
