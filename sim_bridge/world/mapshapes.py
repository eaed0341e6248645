"""Polygons for the generated test maps, in the form polyconvert gives an OSM import.

What a user's ``polyconvert --osm-files`` output holds, and so what this writes (types as
polyconvert names them, with and without ``--osm.keep-full-type``):

* buildings off the roads: ``building``, ``building.yes``, ``building.house``, ``building.apartments``;
* a few walls: ``barrier.wall`` (thin filled strips);
* land use spanning whole blocks *and* the roads between them: ``landuse.residential``,
  ``landuse.grass``, ``residential``;
* a ``natural.wood`` outline far larger than the network, ``fill="0"`` (what a forest
  relation clipped by nobody looks like);
* water (``natural.water``), parking (``amenity.parking``), a park (``leisure.park``);
* tree rows along roads: ``natural.tree_row`` open lines, ``fill="0"``.

Placement is a seeded random draw on the distance-to-road raster: a building's centre must
be further from every lane than its half diagonal plus a margin, and from every other
building.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cp_schemas.geometry.grid import GridSpec

from .aoi import road_surface

__all__ = ["write_shapes", "BUILDING_TYPES"]

BUILDING_TYPES = ("building", "building.yes", "building.house", "building.apartments")
_RES = 1.0  # m per cell of the placement raster
_MARGIN = 3.0  # m between a building and the nearest lane edge


def _poly(pid: str, ptype: str, pts, fill: bool, color: str, layer: int) -> str:
    shape = " ".join(f"{x:.2f},{y:.2f}" for x, y in pts)
    return f'    <poly id="{pid}" type="{ptype}" color="{color}" fill="{int(fill)}" layer="{layer}" shape="{shape}"/>'


def _rect(cx: float, cy: float, w: float, h: float, a: float = 0.0) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    loc = np.array([[-w, -h], [w, -h], [w, h], [-w, h], [-w, -h]]) / 2.0
    return np.stack([cx + loc[:, 0] * c - loc[:, 1] * s, cy + loc[:, 0] * s + loc[:, 1] * c], axis=1)


def _distance_to_road(net_file: Path, bounds) -> tuple[np.ndarray, GridSpec]:
    x0, y0, x1, y1 = bounds
    spec = GridSpec.from_region(x0 - 40, y0 - 40, x1 + 40, y1 + 40, _RES)
    road = road_surface(net_file, spec)
    dist = cv2.distanceTransform((~road).astype(np.uint8), cv2.DIST_L2, 5) * _RES
    return dist, spec


def _place_buildings(rng, dist, spec, n_target: int) -> list[np.ndarray]:
    """Rectangles off the road, not overlapping each other (centre-distance rule)."""
    free_r, free_c = np.nonzero(dist > 6.0)
    if len(free_r) == 0:
        return []
    placed: list[tuple[float, float, float]] = []
    out: list[np.ndarray] = []
    for _ in range(n_target * 6):
        if len(out) >= n_target:
            break
        i = int(rng.integers(len(free_r)))
        cx = spec.origin_x + (free_c[i] + 0.5) * _RES
        cy = spec.origin_y + (free_r[i] + 0.5) * _RES
        w, h = rng.uniform(8.0, 26.0), rng.uniform(8.0, 20.0)
        half = 0.5 * float(np.hypot(w, h))
        if dist[free_r[i], free_c[i]] < half + _MARGIN:
            w, h = w * 0.6, h * 0.6
            half *= 0.6
            if dist[free_r[i], free_c[i]] < half + _MARGIN:
                continue
        if any((cx - px) ** 2 + (cy - py) ** 2 < (half + ph + 2.0) ** 2 for px, py, ph in placed):
            continue
        placed.append((cx, cy, half))
        out.append(_rect(cx, cy, w, h, float(rng.choice([0.0, rng.uniform(-0.3, 0.3)]))))
    return out


def _tree_rows(rng, net, n: int) -> list[np.ndarray]:
    """Open lines 5 m beside randomly chosen straight lanes."""
    edges = [e for e in net.getEdges() if e.getLength() > 40.0]
    out = []
    for k in rng.permutation(len(edges))[:n]:
        shape = np.asarray(edges[int(k)].getShape(), dtype=float)
        d = shape[-1] - shape[0]
        nrm = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-9)
        out.append(shape[[0, -1]] + 5.0 * nrm)
    return out


def write_shapes(net_file: Path, out: Path, seed: int = 7, buildings_per_km2: float = 450.0) -> dict[str, int]:
    """Write the polygon file for network ``net_file``; returns counts per type."""
    import sumolib

    net = sumolib.net.readNet(str(net_file))
    x0, y0, x1, y1 = net.getBoundary()
    rng = np.random.default_rng(seed)
    dist, spec = _distance_to_road(net_file, (x0, y0, x1, y1))
    area_km2 = max((x1 - x0) * (y1 - y0), 1.0) / 1e6
    lines: list[str] = []
    counts: dict[str, int] = {}

    def add(ptype: str, pts, fill: bool, color: str, layer: int) -> None:
        counts[ptype] = counts.get(ptype, 0) + 1
        lines.append(_poly(f"{ptype.replace('.', '_')}_{counts[ptype]}", ptype, pts, fill, color, layer))

    for pts in _place_buildings(rng, dist, spec, max(4, int(round(buildings_per_km2 * area_km2)))):
        add(str(rng.choice(BUILDING_TYPES)), pts, True, "0.6,0.4,0.3", -1)
    w, h = x1 - x0, y1 - y0
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    # land use over whole blocks and the roads between them
    for t in ("landuse.residential", "landuse.grass", "residential"):
        fx, fy = rng.uniform(0.15, 0.85), rng.uniform(0.15, 0.85)
        add(t, _rect(x0 + fx * w, y0 + fy * h, 0.35 * w + 60, 0.3 * h + 60), True, "0.92,0.92,0.89", -3)
    # a forest outline far larger than the map, drawn unfilled
    add("natural.wood", _rect(cx, cy, 3 * w + 2000, 3 * h + 2000, 0.2), False, "0.55,0.77,0.42", -4)
    # water, parking and a park in free space
    for t, color, size in (
        ("natural.water", "0.71,0.82,0.82", 18.0),
        ("amenity.parking", "0.8,0.8,0.8", 14.0),
        ("leisure.park", "0.81,0.96,0.79", 24.0),
    ):
        ok = np.argwhere(dist > size)
        if len(ok):
            r, c = ok[int(rng.integers(len(ok)))]
            add(
                t,
                _rect(spec.origin_x + (c + 0.5) * _RES, spec.origin_y + (r + 0.5) * _RES, size, size),
                True,
                color,
                -2,
            )
    for pts in _tree_rows(rng, net, max(3, int(6 * area_km2**0.5))):
        add("natural.tree_row", pts, False, "0.3,0.6,0.3", 0)
    # walls: thin filled strips beside a few buildings
    free = np.argwhere(dist > 5.0)
    for _ in range(max(2, int(4 * area_km2**0.5))):
        r, c = free[int(rng.integers(len(free)))]
        add(
            "barrier.wall",
            _rect(
                spec.origin_x + (c + 0.5) * _RES,
                spec.origin_y + (r + 0.5) * _RES,
                6.0,
                0.4,
                float(rng.uniform(0, np.pi)),
            ),
            True,
            "0.5,0.5,0.5",
            0,
        )
    out.write_text('<?xml version="1.0" encoding="UTF-8"?>\n<additional>\n' + "\n".join(lines) + "\n</additional>\n")
    return counts
