"""Static occluder maps from files a deployment has: SUMO polygons (``.poly.xml``, the
``<poly shape="x,y x,y ...">`` elements of an additional file) or GeoJSON (Polygon and
MultiPolygon features; outer rings). Coordinates are map metres in the frame the CPMs use (the
local ENU frame of the wire contract): no projection is applied, so a GeoJSON in degrees must be
projected first (a polygon far outside the grid is a loud error, not an empty map).
"""

from __future__ import annotations

import hashlib
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from cp_schemas.geometry.grid import GridSpec
from cp_schemas.geometry.polygons import rasterize_polygons

__all__ = ["read_polygons", "static_map_from_file", "file_sha256"]


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _sumo_polygons(text: str) -> list[np.ndarray]:
    root = ET.fromstring(text)
    out = []
    for poly in root.iter("poly"):
        shape = poly.get("shape", "")
        pts = [tuple(float(v) for v in p.split(",")[:2]) for p in shape.split()]
        if len(pts) >= 3:
            out.append(np.array(pts, dtype=float))
    return out


def _geojson_polygons(data: dict) -> list[np.ndarray]:
    feats = data.get("features", [data]) if data.get("type") == "FeatureCollection" else [data]
    out = []
    for f in feats:
        geom = f.get("geometry", f)
        kind, coords = geom.get("type"), geom.get("coordinates", [])
        polys = [coords] if kind == "Polygon" else coords if kind == "MultiPolygon" else []
        for rings in polys:
            if rings and len(rings[0]) >= 3:
                out.append(np.array([p[:2] for p in rings[0]], dtype=float))
    return out


def read_polygons(path: str | Path) -> list[np.ndarray]:
    """The occluder polygons of a SUMO polygon file or a GeoJSON file (ValueError if none)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ValueError(f"--static-map {path}: {err.strerror}") from None
    try:
        if text.lstrip().startswith("<"):
            polys = _sumo_polygons(text)
        else:
            polys = _geojson_polygons(json.loads(text))
    except (ET.ParseError, json.JSONDecodeError, ValueError, AttributeError, TypeError) as err:
        raise ValueError(f"--static-map {path}: neither SUMO polygons nor GeoJSON ({err})") from None
    if not polys:
        raise ValueError(f"--static-map {path}: no polygon with three or more points")
    return polys


def static_map_from_file(spec: GridSpec, path: str | Path) -> np.ndarray:
    """Bool occluder grid of a polygon file on ``spec`` (ValueError if nothing lands on the grid)."""
    grid = rasterize_polygons(spec, read_polygons(path)).astype(bool)
    if not grid.any():
        raise ValueError(f"--static-map {path}: no polygon covers any cell of the grid (wrong frame or units?)")
    return grid
