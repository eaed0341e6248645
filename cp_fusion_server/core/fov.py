"""Step 2: each agent's field of view on the grid (paper §III-B step 2).

Cells are classified, for one agent at its *estimated* pose, as ``INVISIBLE`` (0),
``VISIBLE_FREE`` (1) or ``VISIBLE_OCCUPIED`` (2).

Method (whole-array, cost proportional to the sensor range, not to the grid):

* Work is cropped to the ``(2R+1)²`` window of cells around each sensor (R = range in cells).
  A cached polar look-up table gives, per window cell, its distance to the window centre and
  its angle bin (``n_bins ≈ 2πR`` bins, so a bin is about one cell wide at full range).
* Per angle bin we compute the *first-hit distance*: the nearest occluder along the bin's
  centre ray. Perceived objects (oriented boxes, optionally dilated) are intersected with the
  rays in closed form (slab method), vectorised over (object, bin) pairs restricted to each
  object's angular span; a static occluder grid is sampled in polar form with ``cv2.remap`` and
  reduced with ``argmax`` along range. Range and the sensor's angular sector cap the same array.
* A cell is visible when its distance is not beyond the first hit of its bin: one gather and
  one compare over the window (in bands of rows that stay in the cache). This is the
  polar-warp + running-max idea with the max reduced to its first index, which removes the
  warp back.
* The whole footprint of every perceived object counts as occupied for the perceiving agent,
  as long as the footprint cell is *covered* by a sensor (within range and sector and not
  behind a static occluder; other objects do not hide it: the agent claims it). Claimed cells
  that are not covered are reported for the self-contradiction check instead of being fused.
* The agent's own footprint is occupied in its own labels (the agent claims to be there);
  this is what check 2.1 tests against the other agents.
* Static occluder cells themselves stay ``INVISIBLE`` for every agent: agents do not report
  the static map, so they make no claim about it.

Approximations (documented, bounded): the sensor sits at the centre of its cell (error at most
half a cell); a cell's visibility is decided along its bin's centre ray (error at most half
a bin, about half a cell at full range); the dense compare runs on distances quantized to
1/64 cell (uint16), which is what keeps the window pass small in memory traffic.

All agents of a step go through ``compute_views`` together: the sparse geometry is batched
over agents, only the dense window pass is per agent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import numpy as np

from cp_schemas.geometry.boxes import rasterize_boxes
from cp_schemas.geometry.grid import GridSpec

from . import parallel
from .fov_geometry import (
    GatheredBoxes,
    GatheredSensors,
    Sensor,
    ViewRequest,
    gather_boxes,
    gather_sensors,
    object_coverage,
    object_first_hits,
)
from .rays import PolarTable, polar_table, quantize_hits

INVISIBLE: int = 0
VISIBLE_FREE: int = 1
VISIBLE_OCCUPIED: int = 2

__all__ = [
    "INVISIBLE",
    "VISIBLE_FREE",
    "VISIBLE_OCCUPIED",
    "Sensor",
    "AgentView",
    "compute_view",
    "compute_views",
    "ViewRequest",
    "rasterize_boxes",
    "polar_table",
]


@dataclass
class AgentView:
    """One agent's labels, stored as a window of the grid (rows r0.., cols c0..).

    Storing windows instead of full grids keeps memory and time proportional to the sensor
    range; ``full_labels`` expands on demand.
    """

    station_id: int
    r0: int
    c0: int
    labels: np.ndarray  # (h, w) uint8 in {INVISIBLE, VISIBLE_FREE, VISIBLE_OCCUPIED}
    occ_rows: np.ndarray  # global rows of the VISIBLE_OCCUPIED cells (may repeat)
    occ_cols: np.ndarray
    ego_rows: np.ndarray  # global cells of the agent's own footprint (on the grid)
    ego_cols: np.ndarray
    obj_cells: np.ndarray  # (n_obj,) footprint cells per perceived object (on the grid)
    obj_covered: np.ndarray  # (n_obj,) of those, cells covered by a sensor

    @property
    def window(self) -> tuple[slice, slice]:
        """Slices of the full grid that ``labels`` covers."""
        h, w = self.labels.shape
        return slice(self.r0, self.r0 + h), slice(self.c0, self.c0 + w)

    @property
    def n_visible(self) -> int:
        """Number of cells the agent labels (free or occupied)."""
        return int(np.count_nonzero(self.labels))

    def full_labels(self, spec: GridSpec) -> np.ndarray:
        """The labels as a full ``(height, width)`` uint8 grid."""
        out = np.zeros(spec.shape, dtype=np.uint8)
        out[self.window] = self.labels
        return out

    def labels_at(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Labels at global cells (INVISIBLE outside the window)."""
        h, w = self.labels.shape
        lr = rows - self.r0
        lc = cols - self.c0
        ok = (lr >= 0) & (lr < h) & (lc >= 0) & (lc < w)
        out = np.zeros(len(rows), dtype=np.uint8)
        out[ok] = self.labels[lr[ok], lc[ok]]
        return out


def compute_view(
    spec: GridSpec,
    station_id: int,
    pose: np.ndarray,
    sensors: list[Sensor],
    objects: np.ndarray,
    margin: float = 0.0,
    ego_size: tuple[float, float] | None = None,
    static: np.ndarray | None = None,
    bin_scale: float = 1.0,
) -> AgentView:
    """Labels of one agent placed at ``pose`` = (x, y, yaw) (its estimated pose).

    ``objects`` are the agent's perceived boxes ``(n, 5)`` = [x, y, yaw, length, width];
    ``margin`` dilates them (metres) for occlusion and footprint; ``ego_size`` = (length, width)
    marks the agent's own footprint occupied; ``static`` is an optional boolean occluder grid.
    """
    req = ViewRequest(station_id, np.asarray(pose, dtype=np.float64), list(sensors), objects, ego_size)
    return compute_views(spec, [req], margin, static, bin_scale)[0]


def compute_views(
    spec: GridSpec,
    requests: list[ViewRequest],
    margin: float = 0.0,
    static: np.ndarray | None = None,
    bin_scale: float = 1.0,
) -> list[AgentView]:
    """Labels of several agents at once.

    The sparse geometry (box cells, box-ray intersections, footprint coverage) is vectorised
    over all agents together, so its per-call overhead is paid once per step; only the dense
    window work (one gather and one compare per sensor) is per agent. With several threads
    (``parallel``) the agents are split into one contiguous chunk per thread, each chunk's
    geometry and windows computed on its thread: every value depends on its own agent only,
    so the views are the same as in one piece.
    """
    if static is not None:
        static = np.asarray(static, dtype=bool)  # a uint8 map (e.g. rasterize_polygons) works too
    n = min(parallel.threads(), len(requests) // 4)
    if n < 2:
        return _views_of(spec, requests, margin, static, bin_scale, inline=False)
    size = -(-len(requests) // n)
    chunks = [requests[i : i + size] for i in range(0, len(requests), size)]
    parts = parallel.map_ordered(lambda c: _views_of(spec, c, margin, static, bin_scale, inline=True), chunks, 2)
    return [v for part in parts for v in part]


def _views_of(
    spec: GridSpec,
    requests: list[ViewRequest],
    margin: float,
    static: np.ndarray | None,
    bin_scale: float,
    inline: bool,
) -> list[AgentView]:
    """``compute_views`` of one chunk of agents (``inline``: its windows on this thread)."""
    res = spec.resolution
    k_agents = len(requests)
    b = gather_boxes(spec, requests, margin)
    sn = gather_sensors(spec, requests, static, bin_scale)
    hit, box_full = object_first_hits(sn, b, res, static is None)
    occupied, obj_cov_all = object_coverage(sn, b, box_full, k_agents)

    # ---- dense work per agent: one gather + one compare per sensor window (on threads)
    n_s = len(sn.geo)
    ego_hd = np.array([math.hypot(q.ego_size[0] / 2, q.ego_size[1] / 2) if q.ego_size else 0.0 for q in requests])
    mount_r = np.array([math.hypot(g[0].mount_x, g[0].mount_y) for g in sn.geo])
    s_ok = (ego_hd[sn.agent] + mount_r + res <= np.array([g[2] for g in sn.geo]) * res) if n_s else np.zeros(0, bool)
    s_bounds = np.searchsorted(sn.agent, np.arange(k_agents + 1))
    ego_ok = np.bincount(sn.agent, weights=s_ok, minlength=k_agents) > 0 if n_s else np.zeros(k_agents, bool)
    dense = _DenseInputs(
        spec=spec,
        requests=requests,
        static=static,
        tables=sn.tables,
        s_geo=sn.geo,
        sr_a=sn.sr,
        sc_a=sn.sc,
        hit_q=_quantized(hit, sn),
        off_s=sn.off,
        nb_s=sn.nb,
        win=_windows(spec, requests, sn, b, ego_ok),
        c_rows=b.c_rows,
        c_cols=b.c_cols,
        occupied=occupied,
        cell_bounds=b.cell_bounds,
        s_bounds=s_bounds,
        obj_start=b.obj_start,
        n_obj=b.n_obj,
        obj_cells=b.cpb,
        obj_covered=obj_cov_all,
    )  # ego boxes counted: never read
    if inline:
        return [_dense_view(dense, k) for k in range(k_agents)]
    return parallel.map_ordered(partial(_dense_view, dense), range(k_agents))


def _quantized(hit: np.ndarray, sn: GatheredSensors) -> np.ndarray:
    """Every sensor's per-bin thresholds (``quantize_hits``); with one table for all sensors
    (one range: the usual case) its scalars instead of per-bin copies (the same values)."""
    if len({id(t) for t in sn.tables}) == 1:
        t = sn.tables[0]
        return quantize_hits(hit, 2.0 * t.radius, t.q_scale)
    return quantize_hits(
        hit,
        np.repeat(np.array([2.0 * t.radius for t in sn.tables]), sn.nb),
        np.repeat(np.array([t.q_scale for t in sn.tables]), sn.nb),
    )


@dataclass
class _DenseInputs:
    """What the per-agent dense pass of ``compute_views`` reads (shared, read-only)."""

    spec: GridSpec
    requests: list[ViewRequest]
    static: np.ndarray | None
    tables: list[PolarTable]
    s_geo: list[tuple[Sensor, float, int, int, int]]
    sr_a: np.ndarray
    sc_a: np.ndarray
    hit_q: np.ndarray  # per bin: first-hit thresholds for the tables' dist_q (uint16)
    off_s: np.ndarray
    nb_s: np.ndarray
    win: _Windows
    c_rows: np.ndarray
    c_cols: np.ndarray
    occupied: np.ndarray
    cell_bounds: np.ndarray
    s_bounds: np.ndarray
    obj_start: np.ndarray
    n_obj: np.ndarray
    obj_cells: np.ndarray
    obj_covered: np.ndarray


@dataclass
class _Windows:
    """Every agent's label window, computed for all agents at once: ``bounds[k]`` = (r0, r1,
    c0, c1), whether its footprint lies inside its sensors' windows, and its footprint cells
    ``e_rows[e_at[k]:e_at[k + 1]]``."""

    bounds: list[tuple[int, int, int, int]]
    ego_inside: list[bool]
    e_rows: np.ndarray
    e_cols: np.ndarray
    e_at: list[int]


def _windows(
    spec: GridSpec, requests: list[ViewRequest], sn: GatheredSensors, b: GatheredBoxes, ego_ok: np.ndarray
) -> _Windows:
    """Each agent's window: its sensors' windows, and its footprint when a sensor's range is
    shorter than the car (``ego_ok``: a sensor's window holds it); clipped into the grid both
    ways (a window wholly off the grid is empty, not huge)."""
    k = len(requests)
    big = np.iinfo(np.int64).max // 4
    lo_r, hi_r, lo_c, hi_c = (np.full(k, v, dtype=np.int64) for v in (big, -big, big, -big))
    if len(sn.geo):
        rad = np.array([g[2] for g in sn.geo], dtype=np.int64)
        s_at = np.searchsorted(sn.agent, np.arange(k + 1))
        has = np.flatnonzero(np.diff(s_at))
        lo_r[has] = np.minimum.reduceat(sn.sr - rad, s_at[has])
        hi_r[has] = np.maximum.reduceat(sn.sr + rad + 1, s_at[has])
        lo_c[has] = np.minimum.reduceat(sn.sc - rad, s_at[has])
        hi_c[has] = np.maximum.reduceat(sn.sc + rad + 1, s_at[has])
    inside = np.array([q.ego_size is None for q in requests], dtype=bool) | ego_ok
    ego_idx = np.flatnonzero(b.c_ego)
    e_rows, e_cols = b.c_rows[ego_idx], b.c_cols[ego_idx]
    e_at = np.searchsorted(ego_idx, b.cell_bounds)
    outside = np.flatnonzero(~inside)
    for i in outside[e_at[outside + 1] > e_at[outside]].tolist():  # footprint beyond the sensors' windows
        er, ec = e_rows[e_at[i] : e_at[i + 1]], e_cols[e_at[i] : e_at[i + 1]]
        lo_r[i], hi_r[i] = min(lo_r[i], int(er.min())), max(hi_r[i], int(er.max()) + 1)
        lo_c[i], hi_c[i] = min(lo_c[i], int(ec.min())), max(hi_c[i], int(ec.max()) + 1)
    some = lo_r < big
    r0 = np.where(some, np.minimum(np.maximum(lo_r, 0), spec.height), 0)
    c0 = np.where(some, np.minimum(np.maximum(lo_c, 0), spec.width), 0)
    r1 = np.maximum(np.where(some, np.minimum(hi_r, spec.height), 0), r0)
    c1 = np.maximum(np.where(some, np.minimum(hi_c, spec.width), 0), c0)
    bounds = list(zip(r0.tolist(), r1.tolist(), c0.tolist(), c1.tolist()))
    return _Windows(bounds, inside.tolist(), e_rows, e_cols, e_at.tolist())


BAND_CELLS = 65536
"""Cells per band of ``visible_cells`` (its index and gather temporaries, ~0.6 MB, stay in the L2
cache: ~20 % faster than one pass over a 501² window, measured alternating)."""


def visible_cells(dist_q: np.ndarray, bin_q: np.ndarray, h_q: np.ndarray) -> np.ndarray:
    """``dist_q <= h_q[bin_q]`` (bool), one band of rows at a time into a reused buffer."""
    height, width = dist_q.shape
    out = np.empty((height, width), dtype=bool)
    rows = max(1, BAND_CELLS // max(width, 1))
    buf = np.empty((min(rows, height), width), dtype=np.uint16)
    for r in range(0, height, rows):
        e = min(r + rows, height)
        h_q.take(bin_q[r:e], mode="wrap", out=buf[: e - r])
        np.less_equal(dist_q[r:e], buf[: e - r], out=out[r:e])
    return out


def _dense_view(d: _DenseInputs, k: int) -> AgentView:
    """One agent's labels: per sensor one gather of the first-hit distances and one compare."""
    spec, q, wn = d.spec, d.requests[k], d.win
    r0, r1, c0, c1 = wn.bounds[k]
    labels = None
    for i in range(d.s_bounds[k], d.s_bounds[k + 1]):
        t = d.tables[i]
        radius, sr, sc = d.s_geo[i][2], int(d.sr_a[i]), int(d.sc_a[i])
        wr0, wr1 = max(0, sr - radius), min(spec.height, sr + radius + 1)
        wc0, wc1 = max(0, sc - radius), min(spec.width, sc + radius + 1)
        if wr1 <= wr0 or wc1 <= wc0:
            continue
        tr0, tc0 = wr0 - (sr - radius), wc0 - (sc - radius)
        tsl = (slice(tr0, tr0 + wr1 - wr0), slice(tc0, tc0 + wc1 - wc0))
        h_q = d.hit_q[d.off_s[i] : d.off_s[i] + d.nb_s[i]]
        v = visible_cells(t.dist_q[tsl], t.bin_q[tsl], h_q)
        if d.static is not None:
            v &= ~d.static[wr0:wr1, wc0:wc1]
        if labels is None and (wr0, wr1, wc0, wc1) == (r0, r1, c0, c1):
            labels = v.view(np.uint8)
        else:
            if labels is None:
                labels = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
            labels[wr0 - r0 : wr1 - r0, wc0 - c0 : wc1 - c0] |= v.view(np.uint8)
    if labels is None:
        labels = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
    ca, cb = d.cell_bounds[k], d.cell_bounds[k + 1]
    occ = d.occupied[ca:cb]
    occ_r, occ_c = d.c_rows[ca:cb][occ], d.c_cols[ca:cb][occ]
    if not wn.ego_inside[k]:  # its claims outside its window are not labelled
        inw = (occ_r >= r0) & (occ_r < r1) & (occ_c >= c0) & (occ_c < c1)
        occ_r, occ_c = occ_r[inw], occ_c[inw]
    labels = np.ascontiguousarray(labels)  # (already is) reshape(-1) below must be a view
    labels.reshape(-1)[(occ_r - r0).astype(np.intp) * labels.shape[1] + (occ_c - c0)] = VISIBLE_OCCUPIED
    ea, eb = wn.e_at[k], wn.e_at[k + 1]
    o0, o1 = d.obj_start[k], d.obj_start[k] + d.n_obj[k]
    return AgentView(
        station_id=q.station_id,
        r0=r0,
        c0=c0,
        labels=labels,
        occ_rows=occ_r,
        occ_cols=occ_c,
        ego_rows=wn.e_rows[ea:eb],
        ego_cols=wn.e_cols[ea:eb],
        obj_cells=d.obj_cells[o0:o1],
        obj_covered=d.obj_covered[o0:o1],
    )
