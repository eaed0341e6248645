"""Static occluders straight from a scenario's files (no simulation): the ``<poly>`` shapes of
its additional files, read with sumolib. Same result as ``SumoWorld.occluders``; useful for
tools that need the static map without running SUMO (a fusion server's static occlusion map,
evaluators, plots)."""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .sensors import Occluders

__all__ = ["additional_files", "occluders_from_files", "occluders_from_sumocfg"]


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


def occluders_from_files(paths, types: tuple[str, ...] | None = None) -> Occluders:
    from sumolib.shapes import polygon

    polys, ids = [], []
    for path in paths:
        for p in polygon.read(str(path)):
            if types is not None and p.type not in types:
                continue
            shape = np.asarray(p.shape, dtype=float)
            if len(shape) >= 3:
                polys.append(shape)
                ids.append(p.id)
    # libsumo lists polygons sorted by id; keep the same order
    order = sorted(range(len(ids)), key=lambda i: ids[i])
    return Occluders([polys[i] for i in order], [ids[i] for i in order])


def occluders_from_sumocfg(sumocfg: str | os.PathLike, types: tuple[str, ...] | None = None) -> Occluders:
    return occluders_from_files(additional_files(sumocfg), types)
