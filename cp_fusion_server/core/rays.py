"""Rays from a sensor cell: the cached polar window and the first hit along every bin's ray.

The geometry behind ``fov`` (see its docstring for the method and its bounded approximations):
a ``(2R+1)²`` window around the sensor with each cell's distance and angle bin, the first-hit
distance per bin on oriented boxes (closed-form slab intersection, vectorised over
(box, bin) pairs) and on a static occluder grid (sampled in polar form with ``cv2.remap``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

__all__ = ["PolarTable", "polar_table", "quantize_hits", "wrap_angle", "pair_first_hits", "static_first_hit"]


@dataclass(frozen=True)
class PolarTable:
    """Cached geometry of a ``(2R+1)²`` window centred on the sensor cell."""

    radius: int  # R, cells
    n_bins: int
    dist: np.ndarray  # (2R+1, 2R+1) float32 distance of each cell centre to the centre, cells
    bin_index: np.ndarray  # (2R+1, 2R+1) intp angle bin of each cell
    bin_angle: np.ndarray  # (n_bins,) centre angle of each bin, rad in [-π, π)
    polar_map: tuple[np.ndarray, np.ndarray]  # cv2 fixed-point map: polar (bins, R+1) -> window
    # the dense pass runs on 16-bit copies (a third less memory traffic than float32 + intp):
    dist_q: np.ndarray  # uint16 round(dist·q_scale) + 1 (≥ 1, so a 0 threshold hides a bin)
    bin_q: np.ndarray  # uint16 bin index
    q_scale: float  # quantization steps per cell (64 up to R ≈ 720 cells)

    def quantize_hits(self, hit: np.ndarray) -> np.ndarray:
        """Per-bin first-hit distances (cells; negative = bin hidden) as uint16 thresholds for
        ``dist_q``: a cell is visible when ``dist_q <= threshold`` (exact to 1/q_scale cell)."""
        return quantize_hits(hit, 2.0 * self.radius, self.q_scale)


def quantize_hits(hit: np.ndarray, two_r: np.ndarray | float, q_scale: np.ndarray | float) -> np.ndarray:
    """``PolarTable.quantize_hits`` of several sensors' bins at once (``two_r``, ``q_scale``:
    each bin's table's 2R and scale)."""
    q = np.floor(np.minimum(hit, two_r) * q_scale) + 1.0
    out: np.ndarray = np.where(hit < 0, 0.0, np.clip(q, 0.0, 65535.0)).astype(np.uint16)
    return out


@lru_cache(maxsize=16)
def polar_table(radius: int, bin_scale: float = 1.0) -> PolarTable:
    """Polar look-up table for a sensor range of ``radius`` cells (cached: ranges repeat)."""
    if radius > 10000:
        raise ValueError("sensor range too long for the grid resolution (more than 10 000 cells)")
    n_bins = max(16, int(math.ceil(2 * math.pi * max(radius, 1) * bin_scale)))
    yy, xx = np.mgrid[-radius : radius + 1, -radius : radius + 1].astype(np.float64)
    dist = np.hypot(xx, yy).astype(np.float32)
    ang = np.arctan2(yy, xx)
    bin_index = (np.floor((ang + math.pi) / (2 * math.pi) * n_bins).astype(np.intp)) % n_bins
    bin_angle = -math.pi + (np.arange(n_bins) + 0.5) * (2 * math.pi / n_bins)
    r = np.arange(radius + 1, dtype=np.float64)
    mx = (radius + r[None, :] * np.cos(bin_angle)[:, None]).astype(np.float32)
    my = (radius + r[None, :] * np.sin(bin_angle)[:, None]).astype(np.float32)
    m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2, nninterpolation=True)
    q_scale = float(min(64.0, 65000.0 / (radius * math.sqrt(2.0) + 2.0)))
    dist_q = (np.round(dist.astype(np.float64) * q_scale) + 1.0).astype(np.uint16)
    bin_q = bin_index.astype(np.uint16)
    for a in (dist, bin_index, bin_angle, dist_q, bin_q):
        a.setflags(write=False)
    return PolarTable(radius, n_bins, dist, bin_index, bin_angle, (m1, m2), dist_q, bin_q, q_scale)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def pair_first_hits(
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
    """Lower ``hit`` (concatenated per-sensor bin arrays, cells) by the (sensor, box) pairs.

    Pair arrays: sensor bin offset ``off`` and bin count ``nb``, sensor position ``sx, sy``
    (metres), box ``b`` (p, 5) and its dilation ``margin``. Only the bins inside each box's
    angular span are intersected (flattened (pair, bin) triples, slab method), so the cost
    grows with the boxes' angular size, not with the number of bins. Per-pair values reach the
    triples by ``np.repeat`` (sequential), not by gathers.
    """
    if len(b) == 0:
        return
    sp = pair_spans(nb, sx, sy, b, margin)
    count = sp.count
    cum = np.cumsum(count)
    if len(cum) == 0 or cum[-1] == 0:
        return
    # the bins of a span that wraps past the last bin continue at the first: each pair is cut
    # into two runs of consecutive flat bins (the second often empty), so flat = base + j
    first_w = sp.first % nb
    n1 = np.minimum(count, nb - first_w)
    # ray direction in the box frame without per-triple trigonometry: the angle is
    # φ0 + j·bw (φ0 per pair), so cos/sin follow from the angle-addition formulas with
    # cos(j·bw), sin(j·bw) (per triple, one multiply-add each). Float32: distances of a few
    # hundred cells need no more.
    f32 = np.float32
    phi0 = -math.pi + (sp.first + 0.5) * sp.bw - b[:, 2]
    per_pair = (
        np.stack([off + first_w, off - n1], axis=1),
        np.stack([n1, count - n1], axis=1),
        sp.bw,
        np.cos(phi0).astype(f32),
        np.sin(phi0).astype(f32),
        -sp.ox.astype(f32),
        -sp.oy.astype(f32),
        sp.hl.astype(f32),
        sp.hw.astype(f32),
    )
    # in chunks of about TRIPLE_CHUNK triples (whole pairs), so that the per-triple temporaries
    # stay in the cache; the minimum over the chunks is the minimum over all
    edges = np.searchsorted(cum, np.arange(TRIPLE_CHUNK, int(cum[-1]), TRIPLE_CHUNK), side="right")
    lo = 0
    for hi in [*np.unique(edges).tolist(), len(b)]:
        if hi > lo:
            _triple_hits(hit, count[lo:hi], [x[lo:hi] for x in per_pair], res)
        lo = max(lo, hi)


TRIPLE_CHUNK = 32768
"""Triples per chunk of ``pair_first_hits`` (float32 temporaries of 128 kB: in the L2 cache)."""


def _triple_hits(hit: np.ndarray, count: np.ndarray, per_pair: list[np.ndarray], res: float) -> None:
    """``pair_first_hits`` for one chunk of pairs (their per-pair values, see there)."""
    base, runs, bw, c0p, s0p, nox, noy, hl, hw = per_pair
    total = int(count.sum())
    if total == 0:
        return
    j = np.arange(total) - np.repeat(np.cumsum(count) - count, count)  # position inside the pair's span
    flat = np.repeat(base.reshape(-1), runs.reshape(-1)) + j
    f32 = np.float32
    jb = (j * np.repeat(bw, count)).astype(f32)
    cj, sj = np.cos(jb), np.sin(jb)
    c0, s0 = np.repeat(c0p, count), np.repeat(s0p, count)
    ddx = c0 * cj - s0 * sj
    ddy = s0 * cj + c0 * sj
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_x = f32(1.0) / ddx
        inv_y = f32(1.0) / ddy
        # slab method, symmetric form: entry/exit along x at a ∓ e, with a = −o·inv, e = h·|inv|
        ax = np.repeat(nox, count) * inv_x
        ay = np.repeat(noy, count) * inv_y
        ex = np.repeat(hl, count) * np.abs(inv_x)
        ey = np.repeat(hw, count) * np.abs(inv_y)
        tmin = np.maximum(ax - ex, ay - ey)
        tmax = np.minimum(ax + ex, ay + ey)
    # a ray parallel to a slab gives ±inf or nan (0·inf): nan compares False, i.e. a miss,
    # which is right unless the sensor lies inside that slab; bins are ~0.6 mrad wide and
    # centred off-axis, so exact parallels do not survive rounding in practice
    ok = (tmax >= tmin) & (tmax >= 0)
    d = np.where(ok, np.maximum(tmin, f32(0.0)), f32(np.inf)) / f32(res)
    np.minimum.at(hit, flat, d.astype(np.float64))


@dataclass
class _Spans:
    """Per (sensor, box) pair: the box in the sensor's frame and the bins its angular span
    covers (``first`` unwrapped, ``count`` bins; 0 for a box round the sensor)."""

    ox: np.ndarray
    oy: np.ndarray
    hl: np.ndarray
    hw: np.ndarray
    bw: np.ndarray
    first: np.ndarray
    count: np.ndarray


def pair_spans(nb: np.ndarray, sx: np.ndarray, sy: np.ndarray, b: np.ndarray, margin: np.ndarray) -> _Spans:
    hl = b[:, 3] / 2 + margin
    hw = b[:, 4] / 2 + margin
    dx = b[:, 0] - sx
    dy = b[:, 1] - sy
    rho = np.hypot(dx, dy)
    half_diag = np.hypot(hl, hw)
    c, s = np.cos(b[:, 2]), np.sin(b[:, 2])
    ox = -(dx * c + dy * s)  # sensor in the box frame
    oy = dx * s - dy * c
    inside = (np.abs(ox) <= hl) & (np.abs(oy) <= hw)  # a box round the sensor would blind it: ignore
    bw = 2 * math.pi / nb
    centre = np.arctan2(dy, dx)
    # angular extent from the four corners (tighter than the circumscribed circle), relative to
    # the centre direction so that it cannot wrap; a box closer than its half diagonal may
    # surround the sensor's direction range: take the whole circle then
    cx = np.stack([hl, -hl, -hl, hl], axis=1)
    cy = np.stack([hw, hw, -hw, -hw], axis=1)
    kx = b[:, 0:1] + cx * c[:, None] - cy * s[:, None] - sx[:, None]
    ky = b[:, 1:2] + cx * s[:, None] + cy * c[:, None] - sy[:, None]
    rel = (np.arctan2(ky, kx) - centre[:, None] + math.pi) % (2 * math.pi) - math.pi
    near = rho <= half_diag
    lo_a = np.where(near, -math.pi, rel.min(axis=1))
    hi_a = np.where(near, math.pi, rel.max(axis=1))
    first = np.floor((centre + lo_a + math.pi) / bw).astype(np.int64)
    last = np.floor((centre + hi_a + math.pi) / bw).astype(np.int64)
    count = np.minimum(last - first + 1, nb)
    count[inside] = 0
    return _Spans(ox, oy, hl, hw, bw, first, count)


def static_first_hit(table: PolarTable, crop: np.ndarray) -> np.ndarray:
    """First-hit distance (cells) per bin to a static occluder window (full (2R+1)² size).

    The occluder cell itself is not visible: the hit distance is half a cell before it.
    """
    polar = cv2.remap(crop, table.polar_map[0], table.polar_map[1], cv2.INTER_NEAREST)
    polar[:, 0] = 0  # a sensor standing in an occluder cell is not blinded by it
    any_hit = polar.any(axis=1)
    first = np.argmax(polar, axis=1).astype(np.float64) - 0.5
    return np.where(any_hit, first, np.inf)
