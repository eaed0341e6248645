"""Static occluders straight from a scenario's files (no simulation): the ``<poly>`` shapes of
its additional files, read with sumolib and sorted into occluders by their type
(``occluder_types``). Same result as ``SumoWorld.occluders``; useful for
tools that need the static map without running SUMO (a fusion server's static occlusion map,
evaluators, plots)."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .occluder_types import OccluderTypeMap, PolygonShape, classify
from .sensors import Occluders

__all__ = ["additional_files", "polygons_from_files", "occluders_from_files", "occluders_of", "occluders_from_sumocfg"]


def additional_files(sumocfg: str | os.PathLike) -> list[Path]:
    """The additional files named in a .sumocfg, resolved relative to it."""
    cfg = Path(sumocfg)
    root = ET.parse(cfg).getroot()
    out: list[Path] = []
    for el in root.iter():
        if el.tag in ("additional-files", "a"):
            for f in str(el.get("value", "")).replace(";", ",").split(","):
                f = f.strip()
                if f:
                    out.append((cfg.parent / f).resolve())
    return out


def _filled(v) -> bool:
    return str(v).strip().lower() in ("1", "true", "yes")


def polygons_from_files(paths) -> list[PolygonShape]:
    """Every ``<poly>`` of the files, sorted by id (the order libsumo lists them in)."""
    from sumolib.shapes import polygon

    out = [
        PolygonShape(str(p.id), str(p.type or ""), np.asarray(p.shape, dtype=float).reshape(-1, 2), _filled(p.fill))
        for path in paths
        for p in polygon.read(str(path))
    ]
    return sorted(out, key=lambda p: p.id)


def occluders_from_files(
    paths,
    types: tuple[str, ...] | None = None,
    type_map: OccluderTypeMap | None = None,
    box: tuple[float, float, float, float] | None = None,
) -> Occluders:
    """The occluding polygons of the files by the type map (``types``: exactly these types
    occlude), clipped to ``box`` when given. ``.classification`` says what was left out."""
    if types is not None:
        type_map = OccluderTypeMap.only_types(types)
    return occluders_of(polygons_from_files(paths), type_map, box)


def occluders_of(
    polygons: list[PolygonShape],
    type_map: OccluderTypeMap | None = None,
    box: tuple[float, float, float, float] | None = None,
) -> Occluders:
    """Classify polygons (``occluder_types.classify``) and build the ``Occluders``."""
    c = classify(polygons, type_map, box)
    occ = Occluders([p.shape for p in c.occluding], [p.id for p in c.occluding])
    occ.classification = c
    return occ


def occluders_from_sumocfg(
    sumocfg: str | os.PathLike,
    types: tuple[str, ...] | None = None,
    type_map: OccluderTypeMap | None = None,
    box: tuple[float, float, float, float] | None = None,
) -> Occluders:
    return occluders_from_files(additional_files(sumocfg), types, type_map, box)
