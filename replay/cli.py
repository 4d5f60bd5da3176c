"""The `survey-replay` command line: its help texts, the parsers of the sub-commands
(each declared by its module in replay/commands) and the dispatch to them.

A problem the user can fix is a SurveyReplayError: it is printed on one line and its exit
code returned (docs/exit-codes.md); anything else is a bug, printed with its traceback (exit 1).
"""
from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from . import __version__
from .errors import SurveyReplayError
from .output.native_stderr import filtered_native_stderr

DESCRIPTION = """\
Post-mission analysis of AUV visual surveys, built on the Cramer-Rao lower
bound (CRLB) of the survey's pose graph. Give it a mission log and it rebuilds
the flown pose graph (DVL, compass, camera links), computes how well every
image position can be known at best, solves the SLAM estimate, finds
featureless stretches, re-plans the survey around them, and writes a report,
CSVs, pictures, a photomosaic and a Rerun recording. Before a mission, its
design tool picks the survey spacings that cover the most area within an
uncertainty budget.

  survey-replay LOG [options]         analyse one log (= survey-replay analyze)
  survey-replay info LOG              what a log holds, the topic of each role
  survey-replay design [options]      sweep survey spacings and pick a plan
  survey-replay simulate OUT          write a synthetic log with ground truth
  survey-replay batch LOG... --out D  analyse many logs on a dask cluster

LOG is an MCAP file, a ROS 1 .bag file or a ROS 2 bag directory."""

EPILOG = """\
exit codes (docs/exit-codes.md):
  0    success
  1    a bug in survey-replay: please report it with the traceback
       (batch: a mission failed; its own code is in the campaign table)
  2    a bad option or value
  3    the input cannot be read: missing, unreadable, corrupt, unsupported
  4    the input lacks what the analysis needs: no DVL or heading topic, no
       image topic without --node-period, too few nodes
  5    an output cannot be written
  130  interrupted

Run 'survey-replay COMMAND --help' for the options of a command. The reference
is in the docs/ folder of the source: analyze.md, logs.md, design.md,
simulate.md, distributed.md."""

#: Sub-command -> (its module, one line for the command list, the description of its --help).
COMMANDS = {
    "analyze": ("replay.commands.analyze", "analyse a survey log: CRLB flown and re-planned, SLAM, report, "
                "recording",
                "Analyse one survey log: dead-reckon the flown pose graph, match the overlapping images, "
                "compute the CRLB of every image position with the links measured and with every link "
                "the model predicts, solve the SLAM estimate (checked against ground truth when the log "
                "has it), re-plan the survey around featureless regions, and write the report, CSVs, "
                "summary picture, photomosaic and Rerun recording, named after the log. 'survey-replay "
                "LOG' is the same command. Reference: docs/analyze.md."),
    "info": ("replay.commands.info", "show a log's format, duration, topics and the topic of each role",
             "Show a log's format, size, duration and topics (type, count, rate), and which topic an "
             "analysis would use for each role (DVL, heading, images, altitude, ground truth), with "
             "the reason in a 'note:' line. The roles an analysis would lack are listed with what to "
             "do. Exits 0 for every readable log. Reference: docs/logs.md."),
    "design": ("replay.commands.design", "sweep survey spacings (d, h) and pick the plan covering most area",
               ""),   # its module words the description (the endurance budgets)
    "simulate": ("replay.commands.simulate", "write a synthetic survey log (MCAP, ROS 1 bag, ROS 2 bag)",
                 "Write a synthetic survey log with ground truth: a boustrophedon survey flown with a little "
                 "current and heading wander, DVL and compass at their rates, images rendered from a "
                 "seeded seabed with featureless rectangles, and the true poses. The same --seed gives "
                 "the same samples in every format. Reference: docs/simulate.md."),
    "batch": ("replay.commands.batch", "analyse many logs on a dask cluster (needs the dask extra)",
              "Analyse a campaign of logs, one task per log, on a dask cluster: a local one of --workers N "
              "processes (default: one per core) or an existing one at --scheduler ADDRESS. Each mission "
              "writes what 'survey-replay LOG --out DIR/<log name>' writes; the campaign's table goes to "
              "DIR/campaign.csv, .json, .md and .png. Exits 0 when every mission succeeded and 1 when any "
              "failed. Needs the dask extra (pip install 'survey-replay[dask]'). Reference: "
              "docs/distributed.md."),
}
ISSUES_URL = "https://github.com/survey-replay/survey-replay/issues"


class _Parser(argparse.ArgumentParser):
    """argparse that exits 2 with a one-line message (no usage dump)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser of the whole command line."""
    return build_parsers()[0]


def build_parsers() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The parser of the whole command line, and each sub-command's by name."""
    parser = _Parser(prog="survey-replay", description=DESCRIPTION, epilog=EPILOG,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"survey-replay {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands", parser_class=_Parser)
    commands: dict[str, argparse.ArgumentParser] = {}
    for name, (module, help_text, description) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=description or help_text)
        importlib.import_module(module).add_arguments(p)
        commands[name] = p
    return parser, commands


def normalise_argv(argv: list[str]) -> list[str]:
    """`survey-replay LOG ...` means `survey-replay analyze LOG ...`."""
    if argv and argv[0] not in COMMANDS and argv[0] not in ("-h", "--help", "--version"):
        return ["analyze", *argv]
    return argv


def main(argv: Sequence[str] | None = None) -> int:
    args_list = normalise_argv(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    if not args_list:
        parser.print_help()
        return 2
    args = parser.parse_args(args_list)
    try:
        module = importlib.import_module(COMMANDS[args.command][0])
        with filtered_native_stderr():       # libjpeg's "Corrupt JPEG data" lines stay off the terminal
            return int(module.run(args) or 0)
    except SurveyReplayError as exc:
        print(f"survey-replay: error: {' '.join(str(exc).split())}", file=sys.stderr)   # one line
        return exc.exit_code
    except KeyboardInterrupt:
        print("survey-replay: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # `survey-replay info LOG | head`: the reader went away; not an error of ours.
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except Exception as exc:  # a bug, not an input problem
        import traceback

        print(f"survey-replay: internal error: {type(exc).__name__}: {exc}\n"
              f"This is a bug in survey-replay; please report it at {ISSUES_URL} with the "
              "traceback below.", file=sys.stderr)
        traceback.print_exc()
        return 1


if __name__ == "__main__":
    sys.exit(main())
