"""`simulate --origin LAT,LON` (a southern origin as typed) and `--drop-images`, through the real
parser; bad values exit 2."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from replay.cli import main
from replay.logs.logfile import read_survey

SMALL = ["--nodes", "12", "--line-length", "1.5", "--d", "0.25", "--h", "0.5", "--image-size", "48x36", "--quiet"]


def test_origin_south_of_the_equator_as_typed(tmp_path: Path) -> None:
    out = tmp_path / "m.mcap"
    assert main(["simulate", str(out), *SMALL, "--origin", "-33.86,151.21"]) == 0
    f = read_survey(out).navsat
    assert f is not None and f.lat[0] == pytest.approx(-33.86, abs=1e-4) and f.lon[0] == pytest.approx(151.21, abs=1e-4)


def test_dropped_images_are_not_written(tmp_path: Path) -> None:
    out = tmp_path / "m.mcap"
    assert main(["simulate", str(out), *SMALL, "--drop-images", "3:5", "--drop-images", "9:9"]) == 0
    s = read_survey(out)
    assert len(s.image_t) == 12 - 4
    dt = 0.25 / 0.2
    expected = np.delete(np.arange(12) * dt, [3, 4, 5, 9])
    assert np.allclose(s.image_t - s.image_t[0], expected - expected[0], atol=1e-6)


@pytest.mark.parametrize("args", [["--origin", "-91,10"], ["--origin", "0,0"], ["--origin", "nan,1"],
                                  ["--origin", "10"], ["--drop-images", "5:2"], ["--drop-images", "a:b"]])
def test_bad_values_exit_2(tmp_path: Path, args: list[str], capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["simulate", str(tmp_path / "m.mcap"), *SMALL, *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert args[0] in err and "Traceback" not in err
