"""Whether this process may start worker processes with multiprocessing's "spawn".

A spawned child imports the parent's main module before it runs anything. The command line
(`survey-replay`, `python -m replay.cli`) guards its entry point, but a user's script that runs
an analysis at module level would run it again in every child. The stages that use worker
processes (matching, the mosaic's link scoring) ask `spawn_is_safe` first and stay in this
process when it says no. The rule lives in `crlb.parallel`, beside the map that starts the
workers (`crlb` cannot import `replay`); this module names it for the stages.
"""
from __future__ import annotations

from crlb.parallel import spawn_is_safe

__all__ = ["spawn_is_safe"]
