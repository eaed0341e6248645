"""Static occluder polygons (buildings, walls) rasterized onto a grid.

The one polygon rule for the whole project: a cell is inside when cv2.fillPoly (8-connected,
sub-cell fixed point) marks it, with pixel centres at cell centres. Ground truth, the
fusion server's static occluder map and the evaluation all call this.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np

from .grid import GridSpec

_SHIFT = 8  # fixed-point bits for sub-cell precision in cv2.fillPoly


def to_pixels(spec: GridSpec, pts: np.ndarray, shift: int = _SHIFT) -> np.ndarray:
    """Map points (..., 2) to OpenCV fixed-point pixel coordinates (col, row) with ``shift``
    fractional bits; pixel centres sit at cell centres. For cv2 drawing with ``shift``."""
    col = (pts[..., 0] - spec.origin_x) / spec.resolution - 0.5
    row = (pts[..., 1] - spec.origin_y) / spec.resolution - 0.5
    return np.round(np.stack([col, row], axis=-1) * (1 << shift)).astype(np.int32)


def rasterize_polygons(spec: GridSpec, polygons: Iterable[np.ndarray]) -> np.ndarray:
    """uint8 grid (height, width): 1 inside any polygon (each an (n, 2) array, n >= 3).

    Each polygon is filled on its own: one ``cv2.fillPoly`` call over several polygons fills
    by edge parity across all of them, so where two overlap (buildings sharing a wall, a
    building inside a larger outline) the overlap is left empty."""
    grid = np.zeros(spec.shape, dtype=np.uint8)
    for p in polygons:
        if len(p) >= 3:
            cv2.fillPoly(grid, [to_pixels(spec, np.asarray(p, dtype=float))], 1, lineType=cv2.LINE_8, shift=_SHIFT)
    return grid
