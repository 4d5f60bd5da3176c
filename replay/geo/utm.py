"""The local UTM zone of an origin (EPSG 326xx north, 327xx south, WGS 84) through pyproj, and
the map of the local ENU frame into its grid.

The grid's north is not true north away from the zone's central meridian: the meridian
convergence gamma (pyproj `Proj.get_factors`) turns the local ENU frame by about
sin(latitude) x (longitude - central meridian) into the grid, up to 3 degrees and more at the
zone's edge and high latitudes, and the point scale factor k (0.9996 on the central meridian)
scales it. Over a survey (a few hundred metres) that map is affine to well below a millimetre:
`UtmGrid.enu_affine` fits it on the exact conversion (ENU -> geodetic by pymap3d, geodetic ->
UTM by pyproj) and says how far the fit is from the exact points.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pyproj import CRS, Proj, Transformer
from pyproj.aoi import AreaOfInterest
from pyproj.database import query_utm_crs_info

from .frames import enu_to_geodetic
from .origin import GeoOrigin


@dataclass(frozen=True)
class EnuAffine:
    """grid = matrix @ [x, y] + offset: local ENU metres -> UTM easting, northing (m).

    max_residual_m: the largest distance between the fit and the exact conversion on the
    points it was fitted on."""

    matrix: np.ndarray
    offset: np.ndarray
    max_residual_m: float

    def apply(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        p = self.matrix @ np.vstack([np.ravel(x), np.ravel(y)]) + self.offset[:, None]
        return p[0].reshape(np.shape(x)), p[1].reshape(np.shape(x))

    @property
    def rotation_deg(self) -> float:
        """Angle from local east to grid east, counter-clockwise, degrees: the meridian
        convergence as PROJ reports it (`UtmGrid.convergence_deg`)."""
        return float(np.degrees(np.arctan2(self.matrix[1, 0], self.matrix[0, 0])))

    @property
    def scale(self) -> float:
        return float(np.sqrt(abs(np.linalg.det(self.matrix))))


@dataclass(frozen=True)
class UtmGrid:
    """A UTM zone: EPSG code, zone number, hemisphere, and the pyproj transformers."""

    epsg: int
    zone: int
    south: bool
    central_meridian_deg: float

    @property
    def name(self) -> str:
        return f"WGS 84 / UTM zone {self.zone}{'S' if self.south else 'N'}"

    def _forward(self) -> Transformer:
        return Transformer.from_crs("EPSG:4326", f"EPSG:{self.epsg}", always_xy=True)

    def to_grid(self, lat: np.ndarray | float, lon: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(easting, northing) metres of geodetic points (degrees)."""
        e, n = self._forward().transform(np.asarray(lon, float), np.asarray(lat, float))
        return np.asarray(e, float), np.asarray(n, float)

    def to_geodetic(self, easting: np.ndarray | float, northing: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(lat, lon) degrees of grid points (metres)."""
        back = Transformer.from_crs(f"EPSG:{self.epsg}", "EPSG:4326", always_xy=True)
        lon, lat = back.transform(np.asarray(easting, float), np.asarray(northing, float))
        return np.asarray(lat, float), np.asarray(lon, float)

    def convergence_deg(self, lat: float, lon: float) -> float:
        """Meridian convergence at a point, degrees (PROJ's `meridian_convergence`: the angle
        by which the local ENU axes are turned counter-clockwise in the grid, about
        (longitude - central meridian) x sin(latitude))."""
        return float(Proj(f"EPSG:{self.epsg}").get_factors(lon, lat).meridian_convergence)

    def scale_factor(self, lat: float, lon: float) -> float:
        """Point scale factor k of the projection at a point."""
        return float(Proj(f"EPSG:{self.epsg}").get_factors(lon, lat).meridional_scale)

    def enu_to_grid(self, origin: GeoOrigin, x: np.ndarray | float,
                    y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Exact (easting, northing) of local ENU points (on the origin's tangent plane)."""
        lat, lon, _ = enu_to_geodetic(origin, x, y, 0.0)
        return self.to_grid(lat, lon)

    def enu_affine(self, origin: GeoOrigin, bbox_m: tuple[float, float, float, float]) -> EnuAffine:
        """The affine map local ENU -> grid fitted (least squares) on a 5 x 5 lattice over
        bbox_m = (x0, y0, x1, y1) metres (widened to at least 1 m), with its residual."""
        x0, y0, x1, y1 = bbox_m
        xs = np.linspace(min(x0, x1 - 1.0), max(x1, x0 + 1.0), 5)
        ys = np.linspace(min(y0, y1 - 1.0), max(y1, y0 + 1.0), 5)
        gx, gy = (v.ravel() for v in np.meshgrid(xs, ys))
        e, n = self.enu_to_grid(origin, gx, gy)
        design = np.column_stack([gx, gy, np.ones_like(gx)])
        coef, *_ = np.linalg.lstsq(design, np.column_stack([e, n]), rcond=None)
        fit = design @ coef
        resid = float(np.max(np.hypot(fit[:, 0] - e, fit[:, 1] - n)))
        return EnuAffine(coef[:2].T.copy(), coef[2].copy(), resid)

    def as_dict(self, origin: GeoOrigin) -> dict:
        """The report's `geo.utm` block, with the convergence and scale at the origin."""
        return {"epsg": self.epsg, "name": self.name, "zone": self.zone, "hemisphere": "S" if self.south else "N",
                "central_meridian_deg": self.central_meridian_deg,
                "meridian_convergence_deg": self.convergence_deg(origin.lat_deg, origin.lon_deg),
                "scale_factor": self.scale_factor(origin.lat_deg, origin.lon_deg)}


def _central_meridian(code: str) -> float:
    """Longitude of natural origin (EPSG parameter 8802) of a UTM CRS, degrees."""
    op = CRS.from_epsg(int(code)).coordinate_operation
    if op is None:
        raise ValueError(f"EPSG:{code} is not a projected CRS")
    return float(next(p.value for p in op.params if p.code == "8802"))


def utm_grid(lat: float, lon: float) -> UtmGrid:
    """The WGS 84 UTM zone of a point, found by pyproj's CRS database (the zones whose area of
    use holds the point); on a zone boundary, or where two zones' areas overlap, the zone whose
    central meridian is nearest (east of a boundary meridian when tied, as the 6-degree rule).
    The Norway and Svalbard exceptions are not applied: any zone maps a survey exactly."""
    found = query_utm_crs_info(datum_name="WGS 84", area_of_interest=AreaOfInterest(lon, lat, lon, lat))
    south = lat < 0
    prefix = "327" if south else "326"
    cands = [c for c in found if c.code.startswith(prefix) and len(c.code) == 5]
    if not cands:      # the poles (UPS) and the antimeridian's edge: take the zone by its meridian
        zone = min(60, max(1, int((lon + 180.0) // 6.0) + 1))
        code = f"{prefix}{zone:02d}"
    else:
        code = min(cands, key=lambda c: (abs(lon - _central_meridian(c.code)), -_central_meridian(c.code))).code
    return UtmGrid(int(code), int(code[3:]), south, _central_meridian(code))
