"""`survey-replay batch` on an in-process LocalCluster: a good, a corrupt and a DVL-less log;
the good mission's files byte for byte those of a single run (timings apart); the campaign
table against the reports; --resume."""
from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import pytest

from replay import cli

from log_fixtures import basic_log, write_log
from mission_logs import small_mission, without_timings

pytestmark = pytest.mark.e2e


def _without_timings(path: Path) -> dict:
    doc = json.loads(path.read_text())
    assert isinstance(doc["timings_s"], dict)
    return without_timings(doc)


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("logs")
    bad = d / "bad.mcap"
    bad.write_bytes(b"this is not an MCAP file at all\n" * 8)
    return {"good": small_mission(d / "good.mcap"), "bad": bad,
            "nodvl": write_log(d / "nodvl.mcap", "mcap", basic_log(n_img=4)[1:])}


def test_batch_campaign_and_single_run_outputs(client, logs, tmp_path, capfd):
    out = tmp_path / "campaign"
    argv = ["batch", *(str(logs[k]) for k in ("good", "bad", "nodvl")), "--out", str(out),
            "--scheduler", client.scheduler.address, "--quiet"]
    assert cli.main(argv) == 1                         # one mission failed -> 1
    err = capfd.readouterr().err
    assert "mission bad failed (exit 3)" in err and "mission nodvl failed (exit 4)" in err

    doc = json.loads((out / "campaign.json").read_text())
    rows = {m["mission"]: m for m in doc["missions"]}
    assert [m["mission"] for m in doc["missions"]] == ["good", "bad", "nodvl"]
    assert doc["summary"] == {"missions": 3, "ok": 1, "failed": 2, "resumed": 0, "failed_missions": ["bad", "nodvl"]}
    assert rows["bad"]["status"] == "failed" and rows["bad"]["exit_code"] == 3
    assert "bad.mcap" in rows["bad"]["message"] and "not an MCAP file" in rows["bad"]["message"]
    assert rows["nodvl"]["exit_code"] == 4 and "no dvl topic" in rows["nodvl"]["message"]
    assert rows["bad"]["max_std_flown_m"] is None

    # The good mission's row is its report's numbers.
    report = json.loads((out / "good" / "good.report.json").read_text())
    g = rows["good"]
    assert (g["status"], g["exit_code"], g["message"]) == ("ok", 0, None)
    assert g["nodes"] == report["flown"]["nodes"] == 36
    assert g["links_measured"] == report["flown"]["links_measured"] > 5
    assert g["links_predicted"] == report["flown"]["links_predicted"]
    assert g["max_std_flown_m"] == report["flown"]["max_std_m"]
    assert g["max_std_replanned_m"] == report["replanned"]["max_std_m"]
    assert g["area_flown_m2"] == report["flown"]["area_m2"] and g["area_replanned_m2"] == report["replanned"]["area_m2"]
    assert g["featureless_fraction"] == report["featureless"]["nodes"] / 36 > 0
    assert g["warnings"] == report["warnings"]
    table = list(csv.DictReader(io.StringIO((out / "campaign.csv").read_text())))
    assert [r["mission"] for r in table] == ["good", "bad", "nodvl"]
    assert table[1]["exit_code"] == "3" and table[1]["max_std_flown_m"] == ""
    assert float(table[0]["max_std_flown_m"]) == g["max_std_flown_m"]
    md = (out / "campaign.md").read_text()
    assert "| bad | **failed** (exit 3) |" in md and "- nodvl (" in md
    assert (out / "campaign.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # Byte for byte what `survey-replay LOG --out DIR/<name>` writes, apart from the timings (the
    # recording carries a fresh recording id and log times, so it is compared by its entities' files only).
    batch_files = {p.name: p.read_bytes() for p in (out / "good").iterdir()}
    assert set(batch_files) == {f"good.{s}" for s in ("report.json", "nodes.csv", "waypoints.csv", "png",
                                                       "rrd", "mosaic.png", "mosaic.pgw")}
    batch_report = _without_timings(out / "good" / "good.report.json")
    assert cli.main([str(logs["good"]), "--out", str(out / "good"), "--quiet"]) == 0
    single_files = {p.name: p.read_bytes() for p in (out / "good").iterdir()}
    assert set(single_files) == set(batch_files)
    for name in batch_files:
        if name.endswith((".report.json", ".rrd")):
            continue
        assert batch_files[name] == single_files[name], name
    single_report = _without_timings(out / "good" / "good.report.json")
    # The one difference: a batch's mission extracts features in one thread (the same features).
    batch_config, single_config = (r["provenance"]["configuration"]["analysis"] for r in (batch_report, single_report))
    assert (batch_config.pop("workers"), single_config.pop("workers")) == (1, 2)
    assert batch_report == single_report
    configs = {m: c["analysis"] for m, c in doc["provenance"]["configuration"].items()}
    assert set(configs) == {"good", "bad", "nodvl"} and configs["bad"]["log"] == str(logs["bad"])


def test_resume_skips_current_missions(client, logs, tmp_path):
    out = tmp_path / "campaign"
    base = ["batch", str(logs["good"]), str(logs["nodvl"]), "--out", str(out), "--scheduler",
            client.scheduler.address, "--quiet", "--no-mosaic", "--rrd-images", "none"]
    assert cli.main(base) == 1
    report = out / "good" / "good.report.json"
    first = report.stat().st_mtime_ns
    assert cli.main([*base, "--resume"]) == 1          # nodvl still fails, good is current
    doc = json.loads((out / "campaign.json").read_text())
    assert [(m["mission"], m["resumed"], m["status"]) for m in doc["missions"]] == [
        ("good", True, "ok"), ("nodvl", False, "failed")]
    assert report.stat().st_mtime_ns == first
    assert "ok (resumed)" in (out / "campaign.md").read_text()
    # Other options: not current any more.
    assert cli.main([*base, "--resume", "--featureless-threshold", "0.2"]) == 1
    assert report.stat().st_mtime_ns > first
    second = report.stat().st_mtime_ns
    # A log that changed: analysed again.
    st = logs["good"].stat()
    os.utime(logs["good"], ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    assert cli.main([*base, "--resume", "--featureless-threshold", "0.2"]) == 1
    assert report.stat().st_mtime_ns > second


def test_two_logs_with_one_name_are_a_usage_error(logs, tmp_path, capfd):
    other = tmp_path / "elsewhere"
    other.mkdir()
    (other / "good.mcap").write_bytes(logs["good"].read_bytes())
    assert cli.main(["batch", str(logs["good"]), str(other / "good.mcap"), "--out", str(tmp_path / "c"),
                     "--workers", "1", "--quiet"]) == 2
    assert "give each log of a batch its own name" in capfd.readouterr().err


def test_a_topic_the_log_lacks_is_worded_with_its_flag(client, logs, tmp_path, capfd):
    """A configuration error of one mission reads as a single run prints it: with the flag."""
    out = tmp_path / "campaign"
    assert cli.main(["batch", str(logs["good"]), "--out", str(out), "--scheduler", client.scheduler.address,
                     "--quiet", "--dvl", "/nope"]) == 1
    row = json.loads((out / "campaign.json").read_text())["missions"][0]
    assert row["exit_code"] == 2 and row["message"].startswith("--dvl /nope: no such topic")
    assert "mission good failed (exit 2): --dvl /nope: no such topic" in capfd.readouterr().err
