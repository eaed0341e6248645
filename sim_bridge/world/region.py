"""The region of interest on a big network: parsed from a flag or picked where traffic drives.

Truth, occluders and evaluation grids are built over the region only (plus the sensor range
round it), never over the whole network: a few km² at 0.5 m is tens of millions of cells per
grid. ``--region`` takes

* ``auto`` or ``auto:SIDE``: a square of SIDE m (default 200) centred on the densest traffic
  of the scenario's routes (``auto_region``), counted from the route files, not from a run, so
  no seed's outcome chooses it;
* ``X0,Y0,X1,Y1``: a rectangle; ``CX,CY,R``: a disc;
* ``net``: the whole network (refused above ``MAX_REGION_CELLS``, with the fix in the message).
"""

from __future__ import annotations

import math
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

from cp_schemas.errors import ConfigurationError

from .aoi import Region

__all__ = [
    "keep_box",
    "crop_rows",
    "RegionTooLarge",
    "parse_region",
    "auto_region",
    "route_edge_weights",
    "check_region_cells",
    "MAX_REGION_CELLS",
    "AUTO_SIDE_M",
]

MAX_REGION_CELLS = 4_000_000  # 1 km x 1 km at 0.5 m: about 16 MB per float32 grid
AUTO_SIDE_M = 200.0
_BIN = 10.0  # m, traffic-density raster


class RegionTooLarge(ConfigurationError):
    """A region whose grids would not fit the memory bound."""


def parse_region(text: str | None):
    """A ``Region`` (``aoi.Region``) from the flag, ``("auto", side)``, ``"net"`` or None."""
    if text is None:
        return None
    t = text.strip().lower()
    if t == "net":
        return "net"
    if t.startswith("auto"):
        _, _, side = t.partition(":")
        return ("auto", float(side) if side else AUTO_SIDE_M)
    try:
        v = [float(x) for x in t.split(",")]
    except ValueError:
        v = []
    if len(v) == 4 and v[2] > v[0] and v[3] > v[1]:
        return Region((v[0] + v[2]) / 2, (v[1] + v[3]) / 2, None, (v[0], v[1], v[2], v[3]))
    if len(v) == 3 and v[2] > 0:
        return Region(v[0], v[1], v[2])
    raise ConfigurationError(f"bad --region {text!r}: use auto[:SIDE] | X0,Y0,X1,Y1 | CX,CY,R | net")


def check_region_cells(bbox, resolution: float, pad: float) -> int:
    """Cells of the fusion grid (region + sensor range); RegionTooLarge above the bound."""
    x0, y0, x1, y1 = bbox
    cells = math.ceil((x1 - x0 + 2 * pad) / resolution) * math.ceil((y1 - y0 + 2 * pad) / resolution)
    if cells > MAX_REGION_CELLS:
        raise RegionTooLarge(
            f"region {x1 - x0:.0f} x {y1 - y0:.0f} m is {cells / 1e6:.1f} M cells at {resolution:g} m "
            f"(bound {MAX_REGION_CELLS / 1e6:.0f} M): pass --region auto, a smaller --region X0,Y0,X1,Y1, "
            "or a coarser --resolution"
        )
    return cells


def _route_files(sumocfg: Path) -> list[Path]:
    root = ET.parse(sumocfg).getroot()
    el = root.find("./input/route-files")
    if el is None:
        return []
    return [
        (sumocfg.parent / f.strip()).resolve() for f in el.get("value", "").replace(";", ",").split(",") if f.strip()
    ]


def route_edge_weights(sumocfg: str | Path, vtype: str | None = None, ids: tuple[str, ...] = ()) -> dict[str, float]:
    """Edge id -> number of vehicles routed over it (route files of the config). ``vtype`` /
    ``ids``: only those vehicles (where the connected vehicles drive)."""
    weights: dict[str, float] = {}
    named: dict[str, list[str]] = {}
    for path in _route_files(Path(sumocfg)):
        for _, el in ET.iterparse(path, events=("end",)):
            if el.tag == "route" and el.get("id") and el.get("edges"):
                named[el.get("id")] = el.get("edges").split()
            if el.tag not in ("vehicle", "trip", "flow"):
                continue
            if vtype is not None and el.get("type") != vtype:
                continue
            if ids and el.get("id") not in ids:
                continue
            child = el.find("route")
            if child is not None and child.get("edges"):
                edges = child.get("edges").split()
            elif el.get("route") in named:
                edges = named[el.get("route")]
            else:
                edges = [e for e in (el.get("from"), *(el.get("via") or "").split(), el.get("to")) if e]
            w = 10.0 if el.tag == "flow" else 1.0
            for e in edges:
                weights[e] = weights.get(e, 0.0) + w
    return weights


def auto_region(
    sumocfg: str | Path,
    net_file: str | Path,
    side: float = AUTO_SIDE_M,
    vtype: str | None = None,
    ids: tuple[str, ...] = (),
):
    """A ``side`` x ``side`` square centred where most routed vehicle-metres lie."""
    import sumolib

    weights = route_edge_weights(sumocfg, vtype, ids)
    if not weights and (vtype is not None or ids):
        weights = route_edge_weights(sumocfg)  # no such vehicles in the files: all traffic
    if not weights:
        raise ConfigurationError(f"--region auto: no routes in {sumocfg}'s route files; pass --region X0,Y0,X1,Y1")
    net = sumolib.net.readNet(str(net_file))
    x0, y0, x1, y1 = net.getBoundary()
    nx, ny = max(1, int(math.ceil((x1 - x0) / _BIN))), max(1, int(math.ceil((y1 - y0) / _BIN)))
    dens = np.zeros((ny, nx), dtype=np.float64)
    for eid, w in weights.items():
        if not net.hasEdge(eid):
            continue
        shape = np.asarray(net.getEdge(eid).getShape(), dtype=float)
        seg = np.diff(shape, axis=0)
        n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / (_BIN / 2)).astype(int))
        pts = np.concatenate(
            [shape[i] + np.linspace(0, 1, k, endpoint=False)[:, None] * seg[i] for i, k in enumerate(n)] + [shape[-1:]]
        )
        c = np.clip(((pts[:, 0] - x0) / _BIN).astype(int), 0, nx - 1)
        r = np.clip(((pts[:, 1] - y0) / _BIN).astype(int), 0, ny - 1)
        np.add.at(dens, (r, c), w)
    k = max(1, int(round(side / _BIN)))
    # window sums by an integral image (no OpenCV thread pool in the calling process: the
    # evaluation forks workers afterwards), windows centred on each bin, zero outside
    pad = np.pad(dens, ((k, k), (k, k)))
    ii = np.pad(pad.cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    h0 = k // 2
    rr = np.arange(ny) + k - h0
    cc = np.arange(nx) + k - h0
    win = (
        ii[rr[:, None] + k, cc[None, :] + k]
        - ii[rr[:, None], cc[None, :] + k]
        - ii[rr[:, None] + k, cc[None, :]]
        + ii[rr[:, None], cc[None, :]]
    )
    r, c = np.unravel_index(int(np.argmax(win)), win.shape)
    cx, cy = float(x0 + (c + 0.5) * _BIN), float(y0 + (r + 0.5) * _BIN)
    h = side / 2.0
    return Region(cx, cy, None, (cx - h, cy - h, cx + h, cy + h))


def keep_box(region, range_m: float, margin: float = 10.0):
    """The region's box grown by twice the sensor range: an agent on the fusion grid (region
    + range) senses up to one range further, nothing beyond can matter, so runs keep only
    vehicles and occluders within. None: no region."""
    if region is None or not hasattr(region, "bbox"):
        return None
    x0, y0, x1, y1 = region.bbox()
    pad = 2.0 * float(range_m) + margin
    return (x0 - pad, y0 - pad, x1 + pad, y1 + pad)


def crop_rows(table: np.ndarray, box) -> np.ndarray:
    """The rows of a vehicle table inside ``box`` (a copy; the whole table when box is None)."""
    if box is None:
        return table.copy()
    x0, y0, x1, y1 = box
    keep = (table["x"] >= x0) & (table["x"] <= x1) & (table["y"] >= y0) & (table["y"] <= y1)
    return table[keep]
