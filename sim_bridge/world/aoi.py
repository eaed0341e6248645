"""Area of interest: the drivable road surface of the evaluated region, rasterized.

Every lane of the SUMO network that passenger cars may use (internal junction lanes
included) is drawn as a thick polyline of the lane's width, and every junction's shape is
filled; the union is then clipped to the *region*: for the shipped roundabout a disc of radius
60 m round the ring centre (the ring, the island's apron and the first ~38 m of each arm: the
part of the intersection where a vehicle's view is blocked by the island and the corner
buildings), for any other network its whole boundary unless ``--aoi-radius`` is given.
Static occluders (buildings, island) are removed from it. Cell rule: a cell is in the AOI when
its centre is (cv2 fixed-point rasterization, the same pixel convention as ``truth.py``).
"""

from __future__ import annotations

from pathlib import Path
from xml.etree import ElementTree as ET

import cv2
import numpy as np

from cp_schemas.geometry.grid import GridSpec
from cp_schemas.geometry.polygons import to_pixels

__all__ = ["net_file_of", "road_surface", "region_mask", "Region"]

_SHIFT = 4


class Region:
    """A disc (cx, cy, radius) or, with radius None, a rectangle (xmin, ymin, xmax, ymax)."""

    def __init__(
        self, cx: float, cy: float, radius: float | None = None, rect: tuple[float, float, float, float] | None = None
    ) -> None:
        self.cx, self.cy, self.radius, self.rect = float(cx), float(cy), radius, rect

    def bbox(self) -> tuple[float, float, float, float]:
        if self.radius is not None:
            r = float(self.radius)
            return (self.cx - r, self.cy - r, self.cx + r, self.cy + r)
        assert self.rect is not None
        return self.rect

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if self.radius is not None:
            return (x - self.cx) ** 2 + (y - self.cy) ** 2 <= self.radius**2
        x0, y0, x1, y1 = self.bbox()
        return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)

    def to_dict(self) -> dict:
        return {"cx": self.cx, "cy": self.cy, "radius": self.radius, "rect": self.rect}


def net_file_of(sumocfg: str | Path) -> Path:
    """The network file named by a .sumocfg."""
    sumocfg = Path(sumocfg)
    root = ET.parse(sumocfg).getroot()
    el = root.find("./input/net-file")
    if el is None:
        raise ValueError(f"{sumocfg}: no <net-file>")
    return (sumocfg.parent / el.get("value", "")).resolve()


def _px(spec: GridSpec, pts: np.ndarray) -> np.ndarray:
    return to_pixels(spec, pts, _SHIFT)


def road_surface(net_file: str | Path, spec: GridSpec, vclass: str = "passenger") -> np.ndarray:
    """Bool grid of the drivable surface (lanes allowing ``vclass`` + junction shapes). An
    evaluation asks twice for one grid (its run and its calibration run): the last few are
    kept, keyed by the net file's path and modification time (a copy is returned)."""
    path = Path(net_file).resolve()
    key = (str(path), path.stat().st_mtime_ns, spec, vclass)
    if key not in _SURFACES:
        if len(_SURFACES) >= 4:
            _SURFACES.pop(next(iter(_SURFACES)))
        _SURFACES[key] = _road_surface(path, spec, vclass)
    return _SURFACES[key].copy()


_SURFACES: dict[tuple, np.ndarray] = {}


def _road_surface(net_file: Path, spec: GridSpec, vclass: str) -> np.ndarray:
    import sumolib

    net = sumolib.net.readNet(str(net_file), withInternal=True)
    grid = np.zeros(spec.shape, dtype=np.uint8)
    for edge in net.getEdges(withInternal=True):
        for lane in edge.getLanes():
            if not lane.allows(vclass):
                continue
            shape = np.asarray(lane.getShape(), dtype=float)
            if len(shape) < 2:
                continue
            th = max(1, int(round(lane.getWidth() / spec.resolution)))
            cv2.polylines(grid, [_px(spec, shape)], False, 1, thickness=th, lineType=cv2.LINE_8, shift=_SHIFT)
    for node in net.getNodes():
        shape = np.asarray(node.getShape(), dtype=float)
        if len(shape) >= 3:
            cv2.fillPoly(grid, [_px(spec, shape)], 1, lineType=cv2.LINE_8, shift=_SHIFT)
    return grid.astype(bool)


def region_mask(spec: GridSpec, region: Region) -> np.ndarray:
    xs, ys = spec.cell_centres()
    return region.contains(xs[None, :], ys[:, None])
