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


def box_spans(
    spec: GridSpec, boxes: np.ndarray, margin: float | np.ndarray = 0.0, clip: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Row spans of each box: ``(box_index, row, col_first, col_last)`` (inclusive, non-empty).

    For a row of cell centres at height y, |u| <= hl and |v| <= hw are two linear interval
    constraints on x; their intersection is the span. Vectorised over (box, row) pairs, so the
    cost is the boxes' height in cells, not their area. ``margin`` may be one value per box.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    e = np.zeros(0, dtype=np.int64)
    if len(b) == 0:
        return e, e, e, e
    res = spec.resolution
    hl = b[:, 3] / 2 + margin + 1e-9
    hw = b[:, 4] / 2 + margin + 1e-9
    c, s = np.cos(b[:, 2]), np.sin(b[:, 2])
    ext_y = np.abs(s) * hl + np.abs(c) * hw
    r0 = np.ceil((b[:, 1] - ext_y - spec.origin_y) / res - 0.5).astype(np.int64)
    r1 = np.floor((b[:, 1] + ext_y - spec.origin_y) / res - 0.5).astype(np.int64)
    if clip:
        r0 = np.maximum(r0, 0)
        r1 = np.minimum(r1, spec.height - 1)
    n_rows = np.maximum(r1 - r0 + 1, 0)
    total = int(n_rows.sum())
    if total == 0:
        return e, e, e, e
    # per-box values reach the (box, row) pairs by np.repeat (sequential, ~3x cheaper than a gather)
    idx = np.repeat(np.arange(len(b)), n_rows)
    rows = np.arange(total) - np.repeat(np.cumsum(n_rows) - n_rows - r0, n_rows)
    dy = spec.origin_y + (rows + 0.5) * res - np.repeat(b[:, 1], n_rows)
    ci, si, hli, hwi = (np.repeat(a, n_rows) for a in (c, s, hl, hw))
    lo = np.full(total, -np.inf)
    hi = np.full(total, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        # |dx c + dy s| <= hl
        nz = np.abs(ci) > 1e-12
        a1 = (-hli - dy * si) / ci
        a2 = (hli - dy * si) / ci
        lo = np.where(nz, np.maximum(lo, np.minimum(a1, a2)), np.where(np.abs(dy * si) <= hli, lo, np.inf))
        hi = np.where(nz, np.minimum(hi, np.maximum(a1, a2)), hi)
        # |-dx s + dy c| <= hw
        nz = np.abs(si) > 1e-12
        b1 = (dy * ci - hwi) / si
        b2 = (dy * ci + hwi) / si
        lo = np.where(nz, np.maximum(lo, np.minimum(b1, b2)), np.where(np.abs(dy * ci) <= hwi, lo, np.inf))
        hi = np.where(nz, np.minimum(hi, np.maximum(b1, b2)), hi)
    x = np.repeat(b[:, 0], n_rows)
    c_first = np.ceil((x + lo - spec.origin_x) / res - 0.5)
    c_last = np.floor((x + hi - spec.origin_x) / res - 0.5)
    if clip:
        c_first = np.maximum(c_first, 0)
        c_last = np.minimum(c_last, spec.width - 1)
    ok = c_last >= c_first
    return idx[ok], rows[ok], c_first[ok].astype(np.int64), c_last[ok].astype(np.int64)


def box_cells(
    spec: GridSpec,
    boxes: np.ndarray,
    margin: float | np.ndarray = 0.0,
    clip: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells covered by each box: ``(rows, cols, box_index)``, int32 arrays of equal length
    (int32 halves the memory traffic of the per-cell work; no grid has 2³¹ rows).

    A cell can appear several times if boxes overlap (once per box). With ``clip`` only cells
    on the grid are returned.
    """
    idx, rows, cf, cl = box_spans(spec, boxes, margin, clip)
    n = cl - cf + 1
    total = int(n.sum())
    if total == 0:
        e = np.zeros(0, dtype=np.int32)
        return e, e, e
    starts = np.cumsum(n) - n
    cols = np.arange(total, dtype=np.int32) - np.repeat((starts - cf).astype(np.int32), n)
    return np.repeat(rows.astype(np.int32), n), cols, np.repeat(idx.astype(np.int32), n)


def rasterize_boxes(spec: GridSpec, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Boolean ``(height, width)`` grid, True where a cell centre lies in any box.

    Used for ground truth and evaluation, so that they share the fusion core's definition.
    """
    out = np.zeros(spec.shape, dtype=bool)
    rows, cols, _ = box_cells(spec, boxes, margin)
    out[rows, cols] = True
    return out
