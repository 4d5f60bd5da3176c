"""Image messages to grey pixels, decoded ahead of the reader on worker threads.

`decode_payload` turns what `image_payload` took from a message into a grey uint8 image or the
reason it cannot be decoded. `ImageTally` keeps the per-image outcome and applies the rule that
a camera does not change size mid-mission. `ImagePipe` decodes on two threads (OpenCV releases
the GIL) and hands the images to a sink in stream order, with a bounded queue.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from . import convert as C
from . import types as T

IMAGE_QUEUE = 6                # images decoding ahead of the sink (bounds memory)


def decode_payload(payload: tuple, reduce: int, scaler: Callable) -> tuple[np.ndarray | None, str | None]:
    """(grey uint8 image, None), or (None, the reason it cannot be decoded)."""
    try:
        return C.decode_image(payload, reduce, scaler), None
    except C.ImageError as exc:
        return None, str(exc)
    except Exception as exc:  # OpenCV errors on hostile data
        return None, f"{type(exc).__name__}: {exc}"


def image_payload(msg: Any, msgtype: str) -> tuple:
    """What `decode_payload` decodes, taken from an image message of `msgtype`; an unreadable
    message gives a payload that decodes to its reason."""
    try:
        return C.compressed_payload(msg) if msgtype == T.COMPRESSED else C.raw_payload(msg)
    except Exception as exc:
        return ("raw", f"unreadable ({exc})", 0, 0, 0, False, np.zeros(0, np.uint8))


class ImageTally:
    """Per image of a topic, in stream order: decoded or not (`ok`), the reasons of the failures
    with their counts (`errors`), and the topic's decoded size (`shape`, (h, w) px, the first
    decoded image's)."""

    def __init__(self) -> None:
        self.ok: list[bool] = []
        self.errors: dict[str, int] = {}
        self.shape: tuple[int, int] | None = None

    def record(self, shape: tuple[int, int] | None, error: str | None) -> bool:
        """Count one image, decoded to `shape` (h, w) or failed with `error`. True if it is kept.
        A camera does not change size mid-mission; a corrupted header (or another camera on the
        topic) would break the footprint model, so a size that differs is dropped and counted."""
        if error is None and self.shape is not None and shape != self.shape:
            assert shape is not None
            error = (f"decoded size {shape[1]}x{shape[0]} differs from the topic's "
                     f"{self.shape[1]}x{self.shape[0]}")
        if error is not None:
            self.errors[error] = self.errors.get(error, 0) + 1
        elif self.shape is None:
            self.shape = shape
        self.ok.append(error is None)
        return error is None


class ImagePipe(ImageTally):
    """Decode images in worker threads, hand them to `sink(index, t_s, image_or_None)` in order."""

    def __init__(self, sink: Callable[[int, float, np.ndarray | None], None], reduce: int) -> None:
        super().__init__()
        self.sink = sink
        self.reduce = reduce
        self.pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="img")
        self.pending: deque = deque()
        self.scaler = C.Mono16Scaler()

    def _decode(self, payload: tuple) -> tuple[np.ndarray | None, str | None]:
        return decode_payload(payload, self.reduce, self.scaler)

    def submit(self, index: int, t: float, payload: tuple) -> None:
        self.pending.append((index, t, self.pool.submit(self._decode, payload)))
        while self.pending and (len(self.pending) > IMAGE_QUEUE or self.pending[0][2].done()):
            self._deliver()

    def _deliver(self) -> None:
        index, t, fut = self.pending.popleft()
        img, err = fut.result()
        shape = None if img is None else (int(img.shape[0]), int(img.shape[1]))
        kept = self.record(shape, err)
        self.sink(index, t, img if kept else None)

    def finish(self) -> None:
        try:
            while self.pending:
                self._deliver()
        finally:
            self.abort()

    def abort(self) -> None:
        """Drop what is still decoding (after an error: the sink is not called again)."""
        self.pending.clear()
        self.pool.shutdown(wait=True, cancel_futures=True)
