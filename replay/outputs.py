"""Atomic output files: they appear whole or not at all, and never over an input."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Callable, Iterable, Iterator

from .errors import OutputError

_PROTECTED: set[Path] = set()


def protect_inputs(paths: Iterable[str | os.PathLike]) -> None:
    """Register input files that no output may replace."""
    for p in paths:
        _PROTECTED.add(Path(p).resolve())


def ensure_output_dir(directory: str | os.PathLike) -> Path:
    """Create `directory` if needed and check it is writable (OutputError, exit 5)."""
    d = Path(directory)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create output directory {d}: {exc.strerror or exc}; "
                          "choose another with --out") from None
    if not os.access(d, os.W_OK | os.X_OK):
        raise OutputError(f"output directory {d} is not writable; choose another with --out")
    return d


def _check_target(path: Path) -> None:
    if path.resolve() in _PROTECTED:
        raise OutputError(f"refusing to write {path}: it is an input file; choose another output path")
    for prot in _PROTECTED:   # a ROS 2 bag directory is an input too
        if prot.is_dir() and prot in path.resolve().parents:
            raise OutputError(f"refusing to write {path} inside the input bag {prot}; use --out")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it is renamed onto `path`.

    For writers that need a file name (Rerun, matplotlib). On error the
    temporary file is removed and `path` is untouched.
    """
    target = Path(path)
    _check_target(target)
    ensure_output_dir(target.parent if str(target.parent) else ".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part" + target.suffix,
                                   dir=target.parent)
    except OSError as exc:
        raise OutputError(f"cannot write {target}: {exc.strerror or exc}") from None
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp creates 0600; an output file should get the usual mode (0666 minus umask).
    umask = os.umask(0)
    os.umask(umask)
    with contextlib.suppress(OSError):
        os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    except OSError as exc:
        raise OutputError(f"cannot write {target}: {exc.strerror or exc}") from None
    finally:
        if tmp_path.exists():
            tmp_path.unlink(missing_ok=True)


def write_atomic(path: str | os.PathLike, data: bytes | str | Callable[[Path], None]) -> Path:
    """Write bytes, text, or whatever `data(tmp_path)` writes, atomically to `path`."""
    with atomic_path(path) as tmp:
        if callable(data):
            data(tmp)
        elif isinstance(data, str):
            tmp.write_text(data, encoding="utf-8")
        else:
            tmp.write_bytes(data)
    return Path(path)
