"""Whether this process may start worker processes with multiprocessing's "spawn".

A spawned child imports the parent's main module before it runs anything. The command line
(`survey-replay`, `python -m replay.cli`) guards its entry point, but a user's script that runs
an analysis at module level would run it again in every child. The stages that use worker
processes (matching, the mosaic's link scoring) ask `spawn_is_safe` first and stay in this
process when it says no.
"""
from __future__ import annotations

import re
import sys

_GUARD = re.compile(r"""^if\s+__name__\s*==\s*['"]__main__['"]\s*:""", re.M)


def spawn_is_safe() -> bool:
    """Whether a spawned child can import this process's main module without side effects:
    run as a module (`python -m`, the child imports it under another name), no main file
    (an interactive session, an embedded interpreter), or a main script with an
    `if __name__ == "__main__":` guard (the console script `survey-replay` has one)."""
    main = sys.modules.get("__main__")
    if main is None or getattr(main, "__spec__", None) is not None:
        return True
    path = getattr(main, "__file__", None)
    if path is None:
        return True
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return _GUARD.search(f.read()) is not None
    except OSError:
        return False
