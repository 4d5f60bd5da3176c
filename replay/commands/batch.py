"""`survey-replay batch LOG... --out DIR [--scheduler ADDRESS | --workers N]`: a campaign of
missions on a dask cluster, each analysed as `survey-replay LOG --out DIR/<log name>` would,
and the campaign table (campaign.csv, .json, .md, .png) in DIR.

Exit 0 when every mission succeeded, 1 when any failed (the table says which, with its exit
code and message); 2 for a bad option, 5 when DIR cannot be written.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..errors import UsageError
from .analyze import add_analysis_options, configs_from_args, for_command_line

#: Feature-extraction threads of each mission: one mission per worker thread.
MISSION_THREADS = 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .cluster_options import add_cluster_options

    parser.add_argument("logs", metavar="LOG", nargs="+", type=Path,
                        help="survey logs: .mcap, ROS 1 .bag, or ROS 2 bag directories")
    parser.add_argument("--out", metavar="DIR", type=Path, required=True,
                        help="campaign directory: DIR/<log name>/ per mission, campaign.* in DIR")
    c = parser.add_argument_group("cluster")
    add_cluster_options(c)
    c.add_argument("--resume", action="store_true",
                   help="skip missions whose report in DIR is already there and current "
                        "(same log files, same options)")
    add_analysis_options(parser, single_log=False)


def mission_tasks(args: argparse.Namespace) -> list:
    """A MissionTask per log, each configured (and validated) as its single run would be."""
    from ..distributed.batch import MissionTask, duplicate_names, fingerprint, mission_name

    dup = duplicate_names(args.logs)
    if dup:
        name, logs = next(iter(dup.items()))
        raise UsageError(f"logs {', '.join(logs)} would all write to {args.out / name}: give each log of a "
                         "batch its own name")
    tasks = []
    for log in args.logs:
        name = mission_name(log)
        one = argparse.Namespace(**{**vars(args), "log": str(log), "out": args.out / name, "workers": MISSION_THREADS,
                                    "quiet": True})
        config, outputs = configs_from_args(one)
        tasks.append(MissionTask(name, Path(log), args.out / name, config, outputs,
                                 fingerprint(Path(log), config, outputs)))
    return tasks


def previous_campaign(out: Path) -> dict[str, dict]:
    """The missions of DIR/campaign.json by name ({} when there is none or it is unreadable)."""
    try:
        doc = json.loads((out / "campaign.json").read_text())
        return {m["mission"]: m for m in doc.get("missions", []) if isinstance(m, dict) and "mission" in m}
    except (OSError, ValueError, TypeError, AttributeError):
        return {}


def run(args: argparse.Namespace) -> int:
    from ..distributed.batch import current_outcome, run_batch
    from ..distributed.campaign import COLUMNS, campaign_document
    from ..distributed.cluster import ClusterSpec, connect, dashboard_link
    from ..output.files import probe_writable, refuse_inputs
    from ..output.progress import ProgressBars
    from .cluster_options import cluster_spec

    spec = cluster_spec(args)
    if spec is None:                     # default: a LocalCluster of one worker per core
        import os

        from ..distributed.cluster import require_dask

        require_dask("survey-replay batch")
        spec = ClusterSpec(workers=max(1, min(len(args.logs), os.cpu_count() or 1)))
    tasks = mission_tasks(args)
    refuse_inputs([args.out / "campaign.json"], args.logs)
    probe_writable(args.out)                                  # exit 5 before any work
    previous = previous_campaign(args.out) if args.resume else {}
    outcomes = {}
    for t in tasks:
        o = current_outcome(t, previous.get(t.name)) if args.resume else None
        if o is not None:
            outcomes[t.name] = o
    todo = [t for t in tasks if t.name not in outcomes]
    if todo:
        with connect(spec) as client, ProgressBars(args.quiet) as bars:
            link = dashboard_link(client)
            where = f"dashboard {link}" if link else "no dashboard (pip install bokeh)"
            update = bars.task(f"missions ({where})", len(tasks), "missions")
            done = [len(outcomes)]
            update(done[0], len(tasks))

            def one_done(_o: object) -> None:
                done[0] += 1
                update(done[0], len(tasks))

            for o in run_batch(client, todo, on_done=one_done, explain=for_command_line):
                outcomes[o.name] = o
    ordered = [outcomes[t.name] for t in tasks]
    doc = campaign_document(ordered, {t.name: {"analysis": t.config.to_dict(), "outputs": t.outputs.to_dict()}
                                      for t in tasks})
    from ..output.campaign import campaign_markdown, write_campaign

    write_campaign(args.out, doc, COLUMNS, png=not args.no_png)
    if not args.quiet:
        print(campaign_markdown(doc), end="")
    failed = [o for o in ordered if not o.ok]
    for o in failed:
        print(f"survey-replay: mission {o.name} failed (exit {o.exit_code}): {o.message}", file=sys.stderr)
    return 1 if failed else 0
