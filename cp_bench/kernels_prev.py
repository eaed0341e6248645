"""The previous ways of ``cp-bench fusion``'s rewritten geometry kernels, kept as the reference
the kernel table (``cp_bench.kernels``) times the current ones against and checks bit for bit.

* ``pair_first_hits_gather``: the first hit per (sensor, box, bin) triple with every per-pair
  value gathered by the triple's pair index and the bin wrapped by a two-sided ``np.where``
  (now: ``np.repeat`` of the per-pair values, a wrapping span cut into two runs of flat bins).
* ``box_spans_gather``: the rows of each box with its per-box values gathered by the row's box
  index (now: ``np.repeat``).
* ``mutual_links_lexsort``: the box consensus's mutual-nearest links by a four-key lexsort of
  the near pairs and ``np.isin`` (now: one sort of a combined key, segment minima, a table).
"""

from __future__ import annotations

import math

import numpy as np

from cp_fusion_server.core.consensus import pairs_within
from cp_fusion_server.core.fov_geometry import ViewRequest, gather_boxes, gather_sensors
from cp_fusion_server.core.rays import pair_spans
from cp_schemas.geometry.grid import GridSpec


def first_hit_inputs(spec: GridSpec, requests: list[ViewRequest]) -> tuple[np.ndarray, tuple]:
    """The per-bin caps and the (sensor, box) pair arrays ``object_first_hits`` passes to
    ``pair_first_hits`` for these agents (no static map, no dilation)."""
    b = gather_boxes(spec, requests, 0.0)
    sn = gather_sensors(spec, requests, None, 1.0)
    cnt = b.n_obj[sn.agent]
    total = int(cnt.sum())
    p_s = np.repeat(np.arange(len(sn.geo)), cnt)
    p_b = np.repeat(b.obj_start[sn.agent], cnt) + np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    args = (sn.bin_angle, sn.off[p_s], sn.nb[p_s], sn.sx[p_s], sn.sy[p_s], b.boxes[p_b], b.marg[p_b], spec.resolution)
    return sn.cap, args


def pair_first_hits_gather(
    hit: np.ndarray,
    bin_angle: np.ndarray,
    off: np.ndarray,
    nb: np.ndarray,
    sx: np.ndarray,
    sy: np.ndarray,
    b: np.ndarray,
    margin: np.ndarray,
    res: float,
) -> None:
    """``core.rays.pair_first_hits`` as it was (same arguments, same bits)."""
    if len(b) == 0:
        return
    sp = pair_spans(nb, sx, sy, b, margin)
    first, count, bw = sp.first, sp.count, sp.bw
    total = int(count.sum())
    if total == 0:
        return
    idx = np.repeat(np.arange(len(b)), count)
    starts = np.cumsum(count) - count
    j = np.arange(total) - starts[idx]
    bins = first[idx] + j
    nbi = nb[idx]
    bins = np.where(bins < 0, bins + nbi, np.where(bins >= nbi, bins - nbi, bins))
    flat = off[idx] + bins
    f32 = np.float32
    phi0 = -math.pi + (first + 0.5) * bw - b[:, 2]
    jb = (j * bw[idx]).astype(f32)
    cj, sj = np.cos(jb), np.sin(jb)
    c0, s0 = np.cos(phi0).astype(f32)[idx], np.sin(phi0).astype(f32)[idx]
    ddx = c0 * cj - s0 * sj
    ddy = s0 * cj + c0 * sj
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_x = f32(1.0) / ddx
        inv_y = f32(1.0) / ddy
        ax = -sp.ox.astype(f32)[idx] * inv_x
        ay = -sp.oy.astype(f32)[idx] * inv_y
        ex = sp.hl.astype(f32)[idx] * np.abs(inv_x)
        ey = sp.hw.astype(f32)[idx] * np.abs(inv_y)
        tmin = np.maximum(ax - ex, ay - ey)
        tmax = np.minimum(ax + ex, ay + ey)
    ok = (tmax >= tmin) & (tmax >= 0)
    d = np.where(ok, np.maximum(tmin, f32(0.0)), f32(np.inf)) / f32(res)
    np.minimum.at(hit, flat, d.astype(np.float64))


def box_spans_gather(spec: GridSpec, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """``cp_schemas.geometry.boxes.box_spans`` as it was (clipped), its four outputs stacked."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    res = spec.resolution
    hl = b[:, 3] / 2 + margin + 1e-9
    hw = b[:, 4] / 2 + margin + 1e-9
    c, s = np.cos(b[:, 2]), np.sin(b[:, 2])
    ext_y = np.abs(s) * hl + np.abs(c) * hw
    r0 = np.maximum(np.ceil((b[:, 1] - ext_y - spec.origin_y) / res - 0.5).astype(np.int64), 0)
    r1 = np.minimum(np.floor((b[:, 1] + ext_y - spec.origin_y) / res - 0.5).astype(np.int64), spec.height - 1)
    n_rows = np.maximum(r1 - r0 + 1, 0)
    total = int(n_rows.sum())
    idx = np.repeat(np.arange(len(b)), n_rows)
    rows = np.arange(total) - np.repeat(np.cumsum(n_rows) - n_rows, n_rows) + r0[idx]
    dy = spec.origin_y + (rows + 0.5) * res - b[idx, 1]
    ci, si, hli, hwi = c[idx], s[idx], hl[idx], hw[idx]
    lo = np.full(total, -np.inf)
    hi = np.full(total, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        nz = np.abs(ci) > 1e-12
        a1 = (-hli - dy * si) / ci
        a2 = (hli - dy * si) / ci
        lo = np.where(nz, np.maximum(lo, np.minimum(a1, a2)), np.where(np.abs(dy * si) <= hli, lo, np.inf))
        hi = np.where(nz, np.minimum(hi, np.maximum(a1, a2)), hi)
        nz = np.abs(si) > 1e-12
        b1 = (dy * ci - hwi) / si
        b2 = (dy * ci + hwi) / si
        lo = np.where(nz, np.maximum(lo, np.minimum(b1, b2)), np.where(np.abs(dy * ci) <= hwi, lo, np.inf))
        hi = np.where(nz, np.minimum(hi, np.maximum(b1, b2)), hi)
    x = b[idx, 0]
    c_first = np.maximum(np.ceil((x + lo - spec.origin_x) / res - 0.5), 0)
    c_last = np.minimum(np.floor((x + hi - spec.origin_x) / res - 0.5), spec.width - 1)
    ok = c_last >= c_first
    return np.concatenate([idx[ok], rows[ok], c_first[ok].astype(np.int64), c_last[ok].astype(np.int64)])


def mutual_links_lexsort(
    px: np.ndarray, py: np.ndarray, owner: np.ndarray, gate: float
) -> tuple[np.ndarray, np.ndarray]:
    """``consensus.mutual_links`` as it was: per (i, owner of j) the nearest j by a lexsort."""
    i, j, d = pairs_within(px, py, gate)
    diff = owner[i] != owner[j]
    i, j, d = i[diff], j[diff], d[diff]
    order = np.lexsort((j, d, owner[j], i))  # per (i, owner of j): nearest first, then lower j
    i, j = i[order], j[order]
    first = np.ones(len(i), dtype=bool)
    first[1:] = (i[1:] != i[:-1]) | (owner[j[1:]] != owner[j[:-1]])
    ni, nj = i[first], j[first]  # nj is owner(nj)'s point nearest ni
    n = len(px)
    code = ni * n + nj
    mutual = np.isin(nj * n + ni, code)
    keep = mutual & (ni < nj)
    return ni[keep], nj[keep]
