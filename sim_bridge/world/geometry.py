"""Whole-array 2-D geometry kernels used by the virtual sensors and ground truth."""

from __future__ import annotations

import numpy as np

__all__ = ["footprint_corners", "polygon_edges", "boxes_edges", "segments_blocked"]


def footprint_corners(x, y, yaw, length, width) -> np.ndarray:
    """Corners of oriented rectangles centred at (x, y): shape (n, 4, 2), counter-clockwise
    starting front-left: FL, RL, RR, FR."""
    x = np.atleast_1d(np.asarray(x, dtype=float))
    y = np.atleast_1d(np.asarray(y, dtype=float))
    yaw = np.atleast_1d(np.asarray(yaw, dtype=float))
    hl = 0.5 * np.atleast_1d(np.asarray(length, dtype=float))
    hw = 0.5 * np.atleast_1d(np.asarray(width, dtype=float))
    c, s = np.cos(yaw), np.sin(yaw)
    # local corner offsets (forward, left)
    fwd = np.stack([hl, -hl, -hl, hl], axis=-1)  # (n, 4)
    left = np.stack([hw, hw, -hw, -hw], axis=-1)
    cx = x[:, None] + fwd * c[:, None] - left * s[:, None]
    cy = y[:, None] + fwd * s[:, None] + left * c[:, None]
    return np.stack([cx, cy], axis=-1)


def polygon_edges(polygons) -> np.ndarray:
    """Edges of closed polygons (list of (k, 2) arrays) as an (E, 4) array [x0, y0, x1, y1]."""
    out = []
    for p in polygons:
        p = np.asarray(p, dtype=float)
        if len(p) >= 2 and np.allclose(p[0], p[-1]):
            p = p[:-1]
        if len(p) < 2:
            continue
        q = np.roll(p, -1, axis=0)
        out.append(np.concatenate([p, q], axis=1))
    if not out:
        return np.zeros((0, 4))
    return np.concatenate(out, axis=0)


def boxes_edges(corners: np.ndarray) -> np.ndarray:
    """(n, 4, 2) corners -> (n, 4, 4) edges [x0, y0, x1, y1]."""
    nxt = np.roll(corners, -1, axis=1)
    return np.concatenate([corners, nxt], axis=-1)


def segments_blocked(
    origin,
    targets: np.ndarray,
    edges: np.ndarray,
    ignore: np.ndarray | None = None,
    eps: float = 1e-6,
    ray_owner: np.ndarray | None = None,
    edge_owner: np.ndarray | None = None,
) -> np.ndarray:
    """For rays origin -> targets[m], is any edge crossed strictly between the two ends?

    origin: (2,); targets: (M, 2); edges: (E, 4) [x0, y0, x1, y1]. Edges not to test for a
    ray: ``ignore`` (M, E) bool, or owners: edge e is skipped for ray m when
    ``edge_owner[e] == ray_owner[m]`` (e.g. the target's own outline). Returns (M,) bool.
    Whole-array, division-free: one (M, E) evaluation, no Python loop.
    """
    targets = np.asarray(targets, dtype=float).reshape(-1, 2)
    M, E = len(targets), len(edges)
    if M == 0 or E == 0:
        return np.zeros(M, dtype=bool)
    ox, oy = float(origin[0]), float(origin[1])
    dx = (targets[:, 0] - ox)[:, None]  # (M, 1) ray direction
    dy = (targets[:, 1] - oy)[:, None]
    ex = edges[:, 2] - edges[:, 0]  # (E,) edge direction
    ey = edges[:, 3] - edges[:, 1]
    wx = edges[:, 0] - ox  # (E,) origin -> edge start
    wy = edges[:, 1] - oy
    den = dx * ey - dy * ex  # (M, E)
    tn = wx * ey - wy * ex  # (E,): t * den, independent of the ray
    un = wx * dy - wy * dx  # (M, E): u * den
    # t = tn/den in (eps, 1-eps) and u = un/den in [0, 1], without dividing: scale by sign(den)
    sg = np.sign(den)
    ad = den * sg
    tns = tn * sg
    un *= sg
    hit = tns > eps * ad
    hit &= tns < (1.0 - eps) * ad
    hit &= un >= 0.0
    hit &= un <= ad
    hit &= ad > 1e-12
    if ignore is not None:
        hit &= ~ignore
    if ray_owner is not None and edge_owner is not None:
        hit &= np.asarray(ray_owner)[:, None] != np.asarray(edge_owner)[None, :]
    return hit.any(axis=1)
