"""The recording's image budget, by hand: the first N images, then every k-th, plus those that
look featureless as they stream."""
from __future__ import annotations

import pytest

from replay.errors import ConfigError
from replay.record.budget import ImageBudget, ImageSelector


def test_stride_keeps_about_as_many_again() -> None:
    assert ImageBudget(10).stride(100) == 9          # 90 left over, 10 more: every 9th
    assert ImageBudget(10).stride(10) == 1 and ImageBudget(None).stride(10 ** 6) == 1
    assert ImageBudget(2000).stride(100_000) == 49


def test_selection_first_n_every_kth_and_featureless() -> None:
    sel = ImageSelector(ImageBudget(10), 100)
    kept = [i for i in range(100) if sel.keep(i, 0.2 if i == 57 else 0.8, True)]
    # density 0.2 < 0.5 x the 90th percentile (0.8): image 57 looks featureless
    assert kept == sorted({*range(10), *range(10, 100, 9), 57})
    assert sel.kept == len(kept)


def test_all_none_and_parse() -> None:
    assert ImageBudget.parse("all").count is None and ImageBudget.parse("none").count == 0
    assert ImageBudget.parse("500").count == 500
    sel = ImageSelector(ImageBudget(0), 10)
    assert not any(sel.keep(i, 0.0, True) for i in range(10))
    sel = ImageSelector(ImageBudget(None), 10)
    assert all(sel.keep(i, 0.9, True) for i in range(10))
    with pytest.raises(ConfigError, match="rrd_images"):
        ImageBudget.parse("lots")
    with pytest.raises(ConfigError):
        ImageBudget(-1)
