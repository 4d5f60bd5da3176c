"""The geo-referenced files of a run, beside the other outputs and named after the log:
`<stem>.mosaic.tif` (GeoTIFF), `<stem>.geojson`, `<stem>.kml` (whenever the run has an origin,
or when --export names them) and the vehicle exports of `--export`: `<stem>.plan` (qgc),
`<stem>.waypoints` (wpl), `<stem>.bhv` (moos). Each is written atomically. Without an origin
the geographic ones are skipped with one warning naming --origin; the MOOS behaviour is still
written in the local frame."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..analysis.config import OutputConfig
from ..analysis.results import Analysis
from ..errors import MissingDataError
from ..geo.reference import GEOGRAPHIC_EXPORTS, GeoReference
from ..mosaic.export import MosaicPicture
from .files import probe_writable, refuse_inputs, write_atomic
from .geo_json import geojson_document, write_geojson
from .geo_kml import write_kml
from .vehicle_exports import Route, moos_text, qgc_plan, route_of, wpl_text

SUFFIX = {"geotiff": ".mosaic.tif", "geojson": ".geojson", "kml": ".kml", "qgc": ".plan", "wpl": ".waypoints",
          "moos": ".bhv"}


@dataclass(frozen=True)
class GeoPaths:
    """Where each geo output would go (all planned up front, checked writable)."""

    files: dict[str, Path]

    @staticmethod
    def plan(report_path: Path, log: Path, exports: tuple[str, ...]) -> GeoPaths:
        stem = report_path.name[: -len(".report.json")]
        kinds = ["geotiff", "geojson", "kml", *[e for e in exports if e not in ("geojson", "kml")]]
        files = {k: report_path.parent / f"{stem}{SUFFIX[k]}" for k in kinds}
        refuse_inputs(files.values(), [log])
        probe_writable(report_path.parent)
        return GeoPaths(files)


def mosaic_picture(a: Analysis) -> MosaicPicture | None:
    """The mosaic's picture for the GeoTIFF, when the run has a mosaic and an origin."""
    if a.mosaic is None or a.geo is None or not a.geo.available:
        return None
    return a.mosaic.mosaic.picture()


def with_geo_outputs(body: dict, written: dict) -> dict:
    """The report body with the geo files under `geo.outputs` and their warnings."""
    body.setdefault("geo", {})["outputs"] = {k: v for k, v in written.items() if k != "warnings"}
    body["warnings"] = [*body["warnings"], *written["warnings"]]
    return body


def flown_depth(a: Analysis) -> tuple[float, str]:
    """(m, source) the median of the log's depth samples over the nodes' time span; MissingDataError
    (exit 4) without a depth topic or samples."""
    d = a.log.survey.depth
    if d is None or not len(d.t):
        raise MissingDataError("--export-altitude depth: the log has no vehicle depth (a std_msgs/Float64 topic "
                               "named *depth*, or name one with --depth TOPIC); or use --export-altitude terrain")
    t = np.asarray(a.trajectory.t, float)
    on = (d.t >= t.min()) & (d.t <= t.max())
    values = d.depth[on] if on.any() else d.depth
    return float(np.median(values)), f"median of {d.topic} over the nodes ({int(len(values))} samples)"


def route_for(a: Analysis, kind: str) -> Route | None:
    """The re-plan with its altitude from the log: the scene depth (median altitude above the
    seabed of the nodes, or its stated source) for terrain, the median flown depth for depth.
    None when the re-plan stage did not complete (the report's `stages` says why)."""
    if a.replanned is None:
        return None
    rp = a.replanned.replan
    cam = a.camera
    if kind == "depth":
        value, source = flown_depth(a)
    else:
        value, source = cam.scene_depth_m, f"scene depth: {cam.scene_depth_source}"
    return route_of(rp.waypoints, rp.waypoint_camera, rp.waypoint_segment, rp.pattern.spacing_d_m or cam.c_thresh_m,
                    kind, value, source, cam.model.speed)


def write_geo_outputs(a: Analysis, paths: GeoPaths, outputs: OutputConfig, picture: MosaicPicture | None) -> dict:
    """Write what the run's origin and --export allow; returns the report's `geo.outputs` block
    and its `warnings` (one naming --origin when geographic outputs were skipped)."""
    geo = a.geo or GeoReference(None, None, "no geo stage")
    written: dict[str, str] = {}
    block: dict = {}
    warnings: list[str] = []
    wanted = set(outputs.exports)
    route = route_for(a, outputs.export_altitude) if wanted & {"qgc", "wpl", "moos"} else None
    if wanted & {"qgc", "wpl", "moos"} and route is None:
        warnings.append("--export: no re-planned survey to export (the re-plan stage did not complete; see the "
                        "report's stages block)")
    if "moos" in wanted and route is not None:
        written["moos"] = str(write_atomic(paths.files["moos"], moos_text(route, geo, Path(a.config.log).name)))
    if geo.available:
        if picture is not None:
            from .geotiff import write_geotiff

            block["geotiff"] = write_geotiff(paths.files["geotiff"], picture, geo)
            written["geotiff"] = str(paths.files["geotiff"])
        doc = geojson_document(a, geo)
        written["geojson"] = str(write_geojson(paths.files["geojson"], doc))
        written["kml"] = str(write_kml(paths.files["kml"], doc))
        if route is not None and "qgc" in wanted:
            written["qgc"] = str(write_atomic(paths.files["qgc"], qgc_plan(route, geo)))
        if route is not None and "wpl" in wanted:
            written["wpl"] = str(write_atomic(paths.files["wpl"], wpl_text(route, geo)))
    else:
        skipped = sorted(wanted & set(GEOGRAPHIC_EXPORTS))
        if skipped:
            warnings.append(f"--export {','.join(skipped)} skipped: no geodetic origin ({geo.reason}); give the "
                            "WGS 84 position of node 0 with --origin LAT,LON")
    if route is not None:
        block["route"] = {"altitude": route.altitude_kind, "altitude_m": route.altitude_m,
                          "altitude_source": route.altitude_source, "frame": route.frame,
                          "camera_spacing_m": route.spacing_m, "waypoints": int(len(route.waypoints))}
    return {"files": written, **block, "warnings": warnings}
