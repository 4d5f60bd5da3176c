"""Where a recording goes: an .rrd file (written under a temporary name and renamed when
complete), a Rerun viewer spawned for the run, and/or a running viewer at a URL."""
from __future__ import annotations

import contextlib
import os
import shutil
import socket
import sys
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from ..errors import OutputError
from ..output.files import atomic_path
from .layout import APP_ID, blueprint

SPAWN_PORT = 9876

# The Rerun SDK's native library allocates with its own mimalloc, which keeps freed pages
# resident: it purges them only at a collection at least a second after the free (a thread
# that stops allocating may not collect again), and then only whole 2 MiB huge pages. Those
# pages are not glibc's, so the analysis's later stages cannot reuse them. Purged at once, in
# 4 KiB pages, they go back: logging the links and ellipses of a 60,000-node survey and
# flushing them left 106-128 MB resident with mimalloc's defaults and 29 MB with these
# (tests/replay/record/test_stream.py). mimalloc reads its options when the library loads,
# so they are set for the first import only; a value the user set in the environment is kept.
RERUN_ALLOCATOR_ENV = {"MIMALLOC_PURGE_DELAY": "0", "MIMALLOC_ALLOW_THP": "0"}


def import_rerun() -> Any:
    """The `rerun` module, its allocator first set to give freed memory back
    (RERUN_ALLOCATOR_ENV). Without effect when the SDK was loaded before. The environment is
    left as it was: a viewer spawned later (`--spawn`) runs with mimalloc's defaults."""
    loaded = "rerun_bindings" in sys.modules
    added = [] if loaded else [name for name in RERUN_ALLOCATOR_ENV if name not in os.environ]
    os.environ.update({name: RERUN_ALLOCATOR_ENV[name] for name in added})
    try:
        import rerun
    finally:
        for name in added:
            os.environ.pop(name, None)
    return rerun


def check_viewer(url: str) -> None:
    """OutputError (exit 5) when nothing listens at a viewer URL (else Rerun retries in the
    background and the run ends with a flush error). The URL's form is checked by the config."""
    u = urlparse(url.replace("rerun+", "", 1))
    port = u.port or (443 if u.scheme == "https" else SPAWN_PORT)
    try:
        socket.create_connection((u.hostname or "", port), timeout=3.0).close()
    except OSError as exc:
        raise OutputError(f"no Rerun viewer at {url} ({exc.strerror or exc}); start one with "
                          "`rerun` or use --spawn / drop --connect") from None


class RecordingStream:
    """A Rerun RecordingStream with its sinks; `rec` is None when there is nowhere to send.

    Only the node and time timelines are kept (no wall-clock log_time / log_tick).
    `warnings` collects problems that do not stop the run (no viewer could be spawned, a live
    viewer went away).
    """

    def __init__(self, *, rrd_path: Path | None = None, spawn: bool = False,
                 connect: str | None = None, recording_name: str | None = None) -> None:
        self.rrd_path = rrd_path
        self.warnings: list[str] = []
        self.rec: Any = None
        self._stack = contextlib.ExitStack()
        if not (rrd_path or spawn or connect):
            return
        if connect:        # before any file is created
            check_viewer(connect)
        rr = import_rerun()
        self.rec = rr.RecordingStream(APP_ID)
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        sinks = []
        if rrd_path is not None:
            tmp = self._stack.enter_context(atomic_path(rrd_path))
            sinks.append(rr.FileSink(str(tmp)))
        if spawn:
            sinks += self._spawn(rr)
        if connect:
            sinks.append(rr.GrpcSink(connect))
        self.rec.set_sinks(*sinks, default_blueprint=blueprint())
        if recording_name:
            self.rec.send_recording_name(recording_name)

    def _spawn(self, rr: Any) -> list:
        url = f"rerun+http://127.0.0.1:{SPAWN_PORT}/proxy"
        try:
            # The viewer installed with rerun-sdk sits beside the interpreter, which may
            # not be on PATH (e.g. running .venv/bin/survey-replay directly).
            exe = Path(sys.executable).parent / "rerun"
            rr.spawn(port=SPAWN_PORT, connect=False, hide_welcome_screen=True, recording=self.rec,
                     executable_path=str(exe) if exe.exists() and not shutil.which("rerun") else None)
            check_viewer(url)
            return [rr.GrpcSink(url)]
        except Exception as exc:   # no display, no viewer binary: keep the file, say so
            first = (f"it is not listening on port {SPAWN_PORT}; no display?" if isinstance(exc, OutputError)
                     else str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__)
            self.warnings.append(f"--spawn: no Rerun viewer could be started ({first}); "
                                 "open the saved recording with `rerun FILE` instead")
            return []

    @property
    def enabled(self) -> bool:
        return self.rec is not None

    def close(self, ok: bool = True) -> Path | None:
        """Flush and disconnect; rename the .rrd into place if `ok` (else drop it)."""
        if self.rec is None:
            return None
        try:
            self.rec.flush(timeout_sec=20.0)
        except RuntimeError as exc:      # a live viewer went away; the file sink is unaffected
            self.warnings.append(f"Rerun viewer stream incomplete: {exc}")
        finally:
            self.rec.disconnect()
        if ok:
            self._stack.close()        # atomic rename
            return self.rrd_path
        self._stack.__exit__(RuntimeError, RuntimeError("aborted"), None)
        return None
