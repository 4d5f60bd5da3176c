"""Keep the C libraries' chatter off the terminal: libjpeg and libpng print warnings about
damaged images ("Corrupt JPEG data: ...") straight to file descriptor 2, below Python, which
breaks the one-line error messages and clutters `--quiet` runs. The reader already counts the
images that cannot be decoded, so those lines say nothing new.

`filtered_native_stderr()` points descriptor 2 at a pipe for the duration; a thread forwards
every line that is not such a codec warning to the real stderr. Python's own `sys.stderr` (the
progress bars, error messages, tracebacks) writes to the real stderr directly, so it keeps its
terminal (colours, live bars) and loses nothing if the process dies.
"""
from __future__ import annotations

import contextlib
import io
import os
import sys
import threading
from collections.abc import Iterator

#: Beginnings of the lines dropped: libjpeg's and libpng's warnings, OpenCV's codec warnings.
CODEC_WARNINGS = ("Corrupt JPEG data", "Premature end of JPEG file", "Invalid SOS parameters",
                  "Bogus ", "Unsupported marker", "JPEG datastream contains no image", "Warning: unknown JFIF",
                  "libpng warning", "libpng error", "[ WARN:")


@contextlib.contextmanager
def filtered_native_stderr(drop: tuple[str, ...] = CODEC_WARNINGS) -> Iterator[None]:
    try:
        sys.stderr.flush()
        real = os.dup(2)
    except (OSError, ValueError, AttributeError):      # no descriptor 2 (embedded, captured)
        yield
        return
    read_fd, write_fd = os.pipe()
    python_stderr = sys.stderr
    sys.stderr = io.TextIOWrapper(os.fdopen(os.dup(real), "wb", buffering=0), encoding="utf-8",
                                  errors="replace", line_buffering=True, write_through=True)

    def forward() -> None:
        with os.fdopen(read_fd, "rb") as pipe:
            for line in pipe:
                if not line.decode("utf-8", "replace").lstrip().startswith(drop):
                    os.write(real, line)

    thread = threading.Thread(target=forward, name="native-stderr", daemon=True)
    thread.start()
    os.dup2(write_fd, 2)
    os.close(write_fd)
    try:
        yield
    finally:
        try:
            sys.stderr.flush()
        finally:
            os.dup2(real, 2)          # the pipe's last writer closes: the thread sees its end
            thread.join(timeout=5)
            # Not closed: whatever took sys.stderr meanwhile (a logging.StreamHandler made by a
            # library imported inside the block) keeps a working stream to the real stderr; the
            # wrapper and its descriptor go when the last reference does.
            sys.stderr = python_stderr
            os.close(real)
