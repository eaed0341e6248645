"""Oriented boxes on the grid: which cells a box covers.

One definition is used everywhere (perceived objects, ego footprints, ground truth,
evaluation): a cell belongs to a box when the cell's *centre* lies inside the (optionally
dilated) box, boundary included. Computed in closed form over a flattened list of candidate
cells, so the cost is proportional to the boxes' area, never to the grid size.

Box arrays are ``(n, 5)`` float: ``[x, y, yaw, length, width]`` (centre, map frame, metres,
radians; length along the heading).
"""

from __future__ import annotations

import numpy as np

from .grid import GridSpec


def box_corners(boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Corners ``(n, 4, 2)`` of each box, counter-clockwise, dilated by ``margin`` metres."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    hl = b[:, 3] / 2 + margin
    hw = b[:, 4] / 2 + margin
    c, s = np.cos(b[:, 2]), np.sin(b[:, 2])
    lx = np.stack([hl, -hl, -hl, hl], axis=1)
    ly = np.stack([hw, hw, -hw, -hw], axis=1)
    x = b[:, 0:1] + lx * c[:, None] - ly * s[:, None]
    y = b[:, 1:2] + lx * s[:, None] + ly * c[:, None]
    return np.stack([x, y], axis=2)


def box_cells(
    spec: GridSpec,
    boxes: np.ndarray,
    margin: float = 0.0,
    clip: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells covered by each box: ``(rows, cols, box_index)``, int64 arrays of equal length.

    A cell can appear several times if boxes overlap (once per box). With ``clip`` only cells
    on the grid are returned.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    empty = np.zeros(0, dtype=np.int64)
    if len(b) == 0:
        return empty, empty, empty
    corners = box_corners(b, margin)
    res = spec.resolution
    # candidate cell range per box: the cells whose centres fall in the corner bounding box
    c0 = np.ceil((corners[:, :, 0].min(axis=1) - spec.origin_x) / res - 0.5).astype(np.int64)
    c1 = np.floor((corners[:, :, 0].max(axis=1) - spec.origin_x) / res - 0.5).astype(np.int64)
    r0 = np.ceil((corners[:, :, 1].min(axis=1) - spec.origin_y) / res - 0.5).astype(np.int64)
    r1 = np.floor((corners[:, :, 1].max(axis=1) - spec.origin_y) / res - 0.5).astype(np.int64)
    if clip:
        c0 = np.maximum(c0, 0)
        r0 = np.maximum(r0, 0)
        c1 = np.minimum(c1, spec.width - 1)
        r1 = np.minimum(r1, spec.height - 1)
    w = np.maximum(c1 - c0 + 1, 0)
    h = np.maximum(r1 - r0 + 1, 0)
    counts = w * h
    total = int(counts.sum())
    if total == 0:
        return empty, empty, empty
    idx = np.repeat(np.arange(len(b)), counts)
    starts = np.cumsum(counts) - counts
    local = np.arange(total) - np.repeat(starts, counts)
    wi = w[idx]
    rows = r0[idx] + local // wi
    cols = c0[idx] + local % wi
    x, y = spec.cell_centre(rows, cols)
    dx = x - b[idx, 0]
    dy = y - b[idx, 1]
    c, s = np.cos(b[idx, 2]), np.sin(b[idx, 2])
    u = dx * c + dy * s
    v = -dx * s + dy * c
    eps = 1e-9
    keep = (np.abs(u) <= b[idx, 3] / 2 + margin + eps) & (np.abs(v) <= b[idx, 4] / 2 + margin + eps)
    return rows[keep], cols[keep], idx[keep]


def rasterize_boxes(spec: GridSpec, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Boolean ``(height, width)`` grid, True where a cell centre lies in any box.

    Used for ground truth and evaluation, so that they share the fusion core's definition.
    """
    out = np.zeros(spec.shape, dtype=bool)
    rows, cols, _ = box_cells(spec, boxes, margin)
    out[rows, cols] = True
    return out
