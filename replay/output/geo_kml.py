"""The survey for Google Earth: a KML 2.2 document with the GeoJSON's features
(`replay.output.geo_json`), one Folder per layer, each property in ExtendedData, written with
xml.etree (no KML library needed for points, lines and polygons). Coordinates lon,lat,0,
clamped to the ground."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from .files import write_atomic

NS = "http://www.opengis.net/kml/2.2"
#: Line colours per layer, KML aabbggrr.
STYLES = {"flown_track": "ff999999", "slam_track": "ffd58c00", "image_footprint": "80ffffff",
          "featureless_region": "ff1a1ad9", "holiday": "ff00a5ff", "replanned_survey": "ff33cc33",
          "replanned_waypoint": "ff33cc33"}


def _coords(points: list) -> str:
    return " ".join(f"{lon!r},{lat!r},0" for lon, lat in points)


def _geometry(parent: ET.Element, g: dict) -> None:
    kind = g["type"]
    if kind == "Point":
        ET.SubElement(ET.SubElement(parent, "Point"), "coordinates").text = _coords([g["coordinates"]])
    elif kind == "LineString":
        line = ET.SubElement(parent, "LineString")
        ET.SubElement(line, "tessellate").text = "1"
        ET.SubElement(line, "coordinates").text = _coords(g["coordinates"])
    elif kind == "Polygon":
        poly = ET.SubElement(parent, "Polygon")
        ring = ET.SubElement(ET.SubElement(poly, "outerBoundaryIs"), "LinearRing")
        ET.SubElement(ring, "coordinates").text = _coords(g["coordinates"][0])
    else:
        raise ValueError(f"no KML for a {kind}")


def _styles(doc: ET.Element) -> None:
    for layer, colour in STYLES.items():
        st = ET.SubElement(doc, "Style", id=layer)
        ls = ET.SubElement(st, "LineStyle")
        ET.SubElement(ls, "color").text = colour
        ET.SubElement(ls, "width").text = "2"
        ps = ET.SubElement(st, "PolyStyle")
        ET.SubElement(ps, "color").text = "40" + colour[2:]


def kml_text(geojson: dict) -> str:
    """KML of a FeatureCollection, one Folder per layer in order of appearance."""
    root = ET.Element("kml", xmlns=NS)
    doc = ET.SubElement(root, "Document")
    ET.SubElement(doc, "name").text = str(geojson.get("name", "survey"))
    _styles(doc)
    folders: dict[str, ET.Element] = {}
    for f in geojson["features"]:
        p = f["properties"]
        layer = p.get("layer", "features")
        if layer not in folders:
            folders[layer] = ET.SubElement(doc, "Folder")
            ET.SubElement(folders[layer], "name").text = layer
        pm = ET.SubElement(folders[layer], "Placemark")
        ET.SubElement(pm, "name").text = layer + "".join(f" {p[k]}" for k in ("node", "region", "holiday", "waypoint")
                                                          if k in p)
        ET.SubElement(pm, "styleUrl").text = f"#{layer}"
        ext = ET.SubElement(pm, "ExtendedData")
        for k, v in p.items():
            ET.SubElement(ET.SubElement(ext, "Data", name=k), "value").text = "" if v is None else str(v)
        _geometry(pm, f["geometry"])
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def write_kml(path: str | Path, geojson: dict) -> Path:
    return write_atomic(path, kml_text(geojson))
