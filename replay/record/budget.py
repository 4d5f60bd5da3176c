"""Which images a recording keeps: a budget, so that its size does not grow without limit.

A day at 1 Hz is 100,000 images; 320 px JPEG thumbnails of all of them would be 1.5 GB. The
default keeps every image up to a count, then every k-th image (k chosen from the mission's
image count so that about as many again are kept), plus every image that looks featureless:
those are the ones an operator wants to see. "Looks featureless" is decided as the images
stream, before the mission's threshold is known: density below half the 90th percentile of the
densities seen so far (the analysis's relative rule, replay.vision.featureless, applied online).
Keypoints are recorded for the kept images; links, poses and bounds always.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..vision.featureless import DEFAULT_FLOOR, DEFAULT_QUANTILE, DEFAULT_RELATIVE

DEFAULT_IMAGE_BUDGET = 2000


@dataclass(frozen=True)
class ImageBudget:
    """`count` images kept in full (None: all; 0: none), then every k-th and the featureless."""

    count: int | None = DEFAULT_IMAGE_BUDGET

    def __post_init__(self) -> None:
        if self.count is not None and (int(self.count) != self.count or self.count < 0):
            raise ConfigError("rrd_images", f"{self.count!r}: use all, none or a count >= 0")

    @staticmethod
    def parse(text: str) -> ImageBudget:
        """'all', 'none' or a count."""
        t = text.strip().lower()
        if t == "all":
            return ImageBudget(None)
        if t == "none":
            return ImageBudget(0)
        try:
            return ImageBudget(int(t))
        except ValueError:
            raise ConfigError("rrd_images", f"{text!r}: use all, none or a count >= 0") from None

    def stride(self, total: int) -> int:
        """k: after the first `count` images, every k-th is kept (about `count` more)."""
        if self.count is None or self.count == 0 or total <= self.count:
            return 1
        return max(1, math.ceil((total - self.count) / self.count))

    def describe(self, total: int) -> str:
        if self.count is None:
            return "every image"
        if self.count == 0:
            return "no image"
        if total <= self.count:
            return f"every image (up to {self.count})"
        return (f"the first {self.count} images, then every {self.stride(total)}-th, and every image that "
                "looked featureless as it streamed (density below half the running 90th percentile)")


class ImageSelector:
    """Decides, image by image in stream order, whether the recording keeps it."""

    def __init__(self, budget: ImageBudget, total: int) -> None:
        self.budget = budget
        self.k = budget.stride(total)
        self._densities: list[float] = []
        self._threshold = DEFAULT_FLOOR
        self.kept = 0

    def keep(self, index: int, density: float, ok: bool) -> bool:
        b = self.budget
        if ok and math.isfinite(density):
            self._densities.append(density)
            if len(self._densities) % 64 == 1:            # the threshold moves slowly: refresh now and then
                ref = float(np.quantile(self._densities[-20_000:], DEFAULT_QUANTILE))
                self._threshold = max(DEFAULT_RELATIVE * ref, DEFAULT_FLOOR)
        if b.count == 0:
            return False
        take = (b.count is None or index < b.count or (index - b.count) % self.k == 0
                or not ok or density < self._threshold)
        self.kept += int(take)
        return take
