"""Step 4: tracking between fusion steps (paper §III-B step 4).

``reset`` (the paper): every step starts from the prior 0.5 (log-odds 0).

``predict`` (BOF-style, Coué et al. 2006, simplified): the previous posterior log-odds are moved
along a per-cell velocity field taken from the perceived objects, then decayed toward log-odds 0
(p = 0.5) by exp(−dt/τ); the result is the prior of the next fusion. The velocity field covers
each object's current footprint *and* its footprint dt earlier, so that the backward warp
(prior(x) = posterior_prev(x − v·dt), bilinear) both fills the new position and vacates the old
one. Only those cells are warped (sparse gather), everything else just decays, so the cost is a
copy of the grid plus the objects' area.
"""

from __future__ import annotations

import math
from typing import Literal

import cv2
import numpy as np

from cp_schemas.geometry.boxes import box_cells
from cp_schemas.geometry.grid import GridSpec

__all__ = ["Tracker", "velocity_cells"]

TrackingMode = Literal["reset", "predict"]


def velocity_cells(
    spec: GridSpec, objects: np.ndarray, dt_s: float, margin: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cells with a velocity from objects ``(n, 8)`` [x, y, vx, vy, yaw, length, width, conf].

    Returns ``(rows, cols, vx, vy)``; a cell touched by several objects gets their mean velocity.
    """
    o = np.asarray(objects, dtype=np.float64).reshape(-1, 8)
    if len(o) == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e, np.zeros(0), np.zeros(0)
    now = o[:, [0, 1, 4, 5, 6]]
    past = now.copy()
    past[:, 0] -= o[:, 2] * dt_s
    past[:, 1] -= o[:, 3] * dt_s
    r, c, i = box_cells(spec, np.concatenate([now, past]), margin)
    if len(r) == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e, np.zeros(0), np.zeros(0)
    i = i % len(o)
    # per-cell means by bincount over the cells' bounding box (no sort: many agents report the
    # same objects, so the cell list is long and full of repeats)
    r0, c0 = int(r.min()), int(c.min())
    w = int(c.max()) - c0 + 1
    n = (int(r.max()) - r0 + 1) * w
    lin = (r - r0).astype(np.int64) * w + (c - c0)
    cnt = np.bincount(lin, minlength=n)
    sx = np.bincount(lin, weights=o[i, 2], minlength=n)
    sy = np.bincount(lin, weights=o[i, 3], minlength=n)
    cells = np.flatnonzero(cnt > 0)  # a bool scan is cheaper than one over int64 counts
    k = cnt[cells]
    return cells // w + r0, cells % w + c0, sx[cells] / k, sy[cells] / k


def _bilinear(grid: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``grid`` at fractional (row, col); 0 outside the grid.

    One ``cv2.remap`` over the points laid out as a small image (about 20x faster than the numpy
    four-corner version). OpenCV quantizes the interpolation weights to 1/32 of a cell, which is
    far below what a constant-velocity prediction can claim.
    """
    n = len(rows)
    if n == 0:
        return np.zeros(0)
    w = 1024
    h = (n + w - 1) // w
    mx = np.full(h * w, -10.0, dtype=np.float32)
    my = np.full(h * w, -10.0, dtype=np.float32)
    mx[:n] = cols
    my[:n] = rows
    out = cv2.remap(
        np.ascontiguousarray(grid),
        mx.reshape(h, w),
        my.reshape(h, w),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return out.reshape(-1)[:n].astype(np.float64)


class Tracker:
    """Holds the previous posterior and produces each step's prior log-odds."""

    def __init__(self, spec: GridSpec, mode: TrackingMode = "reset", tau_s: float = 1.0, clamp: float = 8.0) -> None:
        if mode not in ("reset", "predict"):
            raise ValueError(f"unknown tracking mode {mode!r}")
        self.spec = spec
        self.mode = mode
        self.tau_s = tau_s
        self.clamp = clamp
        self._prev: np.ndarray | None = None
        self._t_ns: int | None = None

    def reset(self) -> None:
        self._prev = None
        self._t_ns = None

    def dt_s(self, t_ns: int) -> float:
        """Seconds since the last committed posterior (0 if none)."""
        return 0.0 if self._t_ns is None else (t_ns - self._t_ns) * 1e-9

    def prior(
        self,
        t_ns: int,
        vel: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray | None:
        """Prior log-odds at ``t_ns``; None means the uniform 0.5 prior (log-odds 0)."""
        if self.mode == "reset" or self._prev is None:
            return None
        dt = self.dt_s(t_ns)
        if dt <= 0:
            return self._prev.copy()
        prior = self._prev * math.exp(-dt / self.tau_s)
        if vel is not None and len(vel[0]):
            rows, cols, vx, vy = vel
            res = self.spec.resolution
            src = _bilinear(self._prev, rows - vy * dt / res, cols - vx * dt / res)
            prior[rows, cols] = src * math.exp(-dt / self.tau_s)
        return prior

    def commit(self, t_ns: int, posterior_logodds: np.ndarray) -> None:
        """Remember the posterior of the step at ``t_ns`` (only needed in predict mode).

        The stored state is clamped to ±``clamp`` log-odds (the usual occupancy-grid guard): with
        repeated observations the sum would otherwise grow until a change takes many steps to show.
        """
        if self.mode == "predict":
            self._prev = np.clip(posterior_logodds, -self.clamp, self.clamp)
            self._t_ns = t_ns
