"""Output files that appear whole or not at all, and never over an input.

`atomic_path` / `write_atomic` write beside the target and rename onto it. Which paths
may be written is decided once, where a run's outputs are planned (`refuse_inputs`): an
output may not be an input file, nor lie inside an input (a ROS 2 bag is a directory).
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from ..errors import OutputError


def refuse_inputs(targets: Iterable[str | os.PathLike], inputs: Iterable[str | os.PathLike]) -> None:
    """OutputError (exit 5) if a target is one of `inputs` or lies inside an input directory."""
    protected = [Path(p).resolve() for p in inputs]
    for target in targets:
        t = Path(target).resolve()
        for prot in protected:
            if t == prot:
                raise OutputError(f"refusing to write {target}: it is an input file; "
                                  "choose another output path")
            if prot.is_dir() and prot in t.parents:
                raise OutputError(f"refusing to write {target} inside the input bag {prot}; use --out")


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


def probe_writable(directory: str | os.PathLike) -> None:
    """Fail early (exit 5) if files cannot be created in `directory` (os.access lies to root)."""
    d = ensure_output_dir(directory)
    try:
        fd, tmp = tempfile.mkstemp(prefix=".survey-replay-probe.", dir=d)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise OutputError(f"cannot write in output directory {d}: "
                          f"{exc.strerror or exc}; choose another with --out") from None


def default_file_mode() -> int:
    """The mode of a normally created file (0666 minus the umask); mkstemp creates 0600."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it is renamed onto `path`.

    For writers that need a file name (Rerun, matplotlib). On error the
    temporary file is removed and `path` is untouched.
    """
    target = Path(path)
    ensure_output_dir(target.parent if str(target.parent) else ".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part" + target.suffix,
                                   dir=target.parent)
    except OSError as exc:
        raise OutputError(f"cannot write {target}: {exc.strerror or exc}") from None
    os.close(fd)
    tmp_path = Path(tmp)
    with contextlib.suppress(OSError):
        os.chmod(tmp_path, default_file_mode())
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
