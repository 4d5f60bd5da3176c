"""The mosaic's GeoTIFF read back with rasterio (GDAL), as a GIS opens it: its CRS is the UTM
zone of the origin, its transform north up in the grid, tiled, compressed, with alpha; and a
bright mark drawn at a known local ENU position lands at that position's WGS 84 coordinates
(PROJ's topocentric conversion, not the code's pymap3d) within 0.05 m, for origins near the
equator, south of it, at 60 N, and beside a UTM zone boundary (where the convergence is
largest: unhandled, it would move the mark metres)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

rasterio = pytest.importorskip("rasterio")
from pyproj import Geod, Transformer  # noqa: E402
from rasterio.warp import transform as warp_transform  # noqa: E402

from replay.geo import GeoOrigin  # noqa: E402
from replay.geo.reference import GeoReference  # noqa: E402
from replay.mosaic.export import MosaicPicture, WorldFile  # noqa: E402
from replay.output.geotiff import write_geotiff  # noqa: E402

# (lat, lon, EPSG by the 6-degree zone rule)
ORIGINS = {"equator": (0.2, 10.0, 32632), "south": (-33.86, 151.21, 32756), "60N": (60.0, 25.0, 32635),
           "zone edge": (45.0, 11.9995, 32632)}
MPP = 0.02
MARK_PX = (1800, 300)           # (col, row) of the mark's centre in the mosaic


def enu_to_lat_lon(lat0: float, lon0: float, x: float, y: float) -> tuple[float, float]:
    tr = Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={lat0} +lon_0={lon0} +h_0=0")
    lon, lat, _ = tr.transform(x, y, 0.0, direction="INVERSE")
    return float(lat), float(lon)


def picture() -> MosaicPicture:
    """2000 x 1500 px at 2 cm (40 m x 30 m, top-left pixel centre at ENU (30, 20) m), grey 60,
    a 5 x 5 px mark of 255 at MARK_PX, the left 100 columns unseen (alpha 0)."""
    gray = np.full((1500, 2000), 60, np.uint8)
    alpha = np.full_like(gray, 255)
    alpha[:, :100] = 0
    c, r = MARK_PX
    gray[r - 2:r + 3, c - 2:c + 3] = 255
    return MosaicPicture(gray, alpha, WorldFile(MPP, 30.0, 20.0), 1)


@pytest.fixture(scope="module", params=list(ORIGINS))
def written(request, tmp_path_factory) -> tuple[str, Path, dict]:
    lat, lon, _ = ORIGINS[request.param]
    path = tmp_path_factory.mktemp("tif") / "m.mosaic.tif"
    info = write_geotiff(path, picture(), GeoReference.at(GeoOrigin(lat, lon)))
    return request.param, path, info


def test_crs_transform_and_layout(written) -> None:
    name, path, info = written
    with rasterio.open(path) as ds:
        assert ds.crs.to_epsg() == ORIGINS[name][2] == info["epsg"]
        t = ds.transform
        assert t.b == 0 and t.d == 0 and t.a > 0 and t.e == -t.a      # north up in the grid, square pixels
        assert t.a == pytest.approx(MPP, rel=1e-3)                    # the resolution kept (scale ~0.9996)
        assert ds.count == 2 and ds.colorinterp[1] == rasterio.enums.ColorInterp.alpha
        assert ds.profile["tiled"] and ds.block_shapes[0] == (256, 256)
        assert ds.compression == rasterio.enums.Compression.deflate
        assert ds.dtypes == ("uint8", "uint8")


def test_a_known_pixel_is_at_its_geographic_position(written) -> None:
    name, path, _ = written
    lat0, lon0, _ = ORIGINS[name]
    with rasterio.open(path) as ds:
        grey, alpha = ds.read(1).astype(float), ds.read(2)
        w = np.where((alpha > 0) & (grey > 100), grey - 60.0, 0.0)
        rows, cols = np.indices(w.shape)
        col, row = (w * cols).sum() / w.sum() + 0.5, (w * rows).sum() / w.sum() + 0.5     # centre of the mark
        e, n = ds.transform @ (col, row)
        lon, lat = warp_transform(ds.crs, "EPSG:4326", [e], [n])
    x, y = 30.0 + MPP * MARK_PX[0], 20.0 - MPP * MARK_PX[1]
    want_lat, want_lon = enu_to_lat_lon(lat0, lon0, x, y)
    _, _, dist = Geod(ellps="WGS84").inv(lon[0], lat[0], want_lon, want_lat)
    assert dist < 0.05, f"{name}: the mark is {dist:.3f} m from where it belongs"


def test_unseen_pixels_are_transparent(written) -> None:
    _, path, _ = written
    with rasterio.open(path) as ds:
        alpha = ds.read(2)
        seen = alpha > 0
    # 1900 x 1500 seen pixels of 2 cm (the left 100 columns are unseen), to a pixel at the edges
    assert seen.sum() == pytest.approx(1900 * 1500, rel=0.005)
    assert alpha[0, 0] == 0          # the unseen strip on the left


def test_blocks_resample_as_one_warp(monkeypatch) -> None:
    import replay.output.geotiff as G

    rng = np.random.default_rng(0)
    gray = rng.integers(0, 255, (700, 900), dtype=np.uint8)
    pic = MosaicPicture(gray, np.full_like(gray, 255), WorldFile(0.01, -3.0, 2.0), 1)
    geo = GeoReference.at(GeoOrigin(60.0, 25.0))
    whole, _ = G.grid_raster(pic, geo)
    monkeypatch.setattr(G, "BLOCK", 128)
    blocks, _ = G.grid_raster(pic, geo)
    assert whole.shape[0] > 128 and np.array_equal(whole, blocks)
