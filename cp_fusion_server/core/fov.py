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
  one compare over the window. This is the polar-warp + running-max idea with the max reduced
  to its first index, which removes the warp back.
* The whole footprint of every perceived object counts as occupied for the perceiving agent,
  as long as the footprint cell is *covered* by a sensor (within range and sector and not
  behind a static occluder; other objects do not hide it: the agent claims it). Claimed cells
  that are not covered are reported for the self-contradiction check instead of being fused.
* The agent's own footprint is occupied in its own labels (the agent claims to be there);
  this is what check 2.1 tests against the other agents.
* Static occluder cells themselves stay ``INVISIBLE`` for every agent: agents do not report
  the static map, so they make no claim about it.

Approximations (documented, bounded): the sensor sits at the centre of its cell (error at most
half a cell), and a cell's visibility is decided along its bin's centre ray (error at most half
a bin, about half a cell at full range).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from .boxes import box_cells, rasterize_boxes
from .grid import GridSpec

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
    "rasterize_boxes",
    "polar_table",
]


@dataclass(frozen=True)
class Sensor:
    """One sensor of an agent: angular FoV (rad, 2π = all round), range (m), mounting pose
    in the vehicle frame (x forward, y left, yaw CCW)."""

    fov: float = 2 * math.pi
    range: float = 50.0
    mount_x: float = 0.0
    mount_y: float = 0.0
    mount_yaw: float = 0.0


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
    obj_cell_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    obj_cell_cols: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    obj_cell_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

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


@dataclass(frozen=True)
class PolarTable:
    """Cached geometry of a ``(2R+1)²`` window centred on the sensor cell."""

    radius: int  # R, cells
    n_bins: int
    dist: np.ndarray  # (2R+1, 2R+1) float32 distance of each cell centre to the centre, cells
    bin_index: np.ndarray  # (2R+1, 2R+1) intp angle bin of each cell
    bin_angle: np.ndarray  # (n_bins,) centre angle of each bin, rad in [-π, π)
    polar_map: tuple[np.ndarray, np.ndarray]  # cv2 fixed-point map: polar (bins, R+1) -> window


@lru_cache(maxsize=16)
def polar_table(radius: int, bin_scale: float = 1.0) -> PolarTable:
    """Polar look-up table for a sensor range of ``radius`` cells (cached: ranges repeat)."""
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
    for a in (dist, bin_index, bin_angle):
        a.setflags(write=False)
    return PolarTable(radius, n_bins, dist, bin_index, bin_angle, (m1, m2))


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _box_first_hit(
    table: PolarTable, sx: float, sy: float, boxes: np.ndarray, margin: float, res: float
) -> np.ndarray:
    """First-hit distance (cells) per bin from the sensor at (sx, sy) (metres) to the boxes.

    Only the bins inside each box's angular span are intersected (flattened (box, bin) pairs),
    so the cost grows with the boxes' angular size, not with the number of bins.
    """
    n_bins = table.n_bins
    hit = np.full(n_bins, np.inf, dtype=np.float64)
    if len(boxes) == 0:
        return hit
    b = boxes
    hl = b[:, 3] / 2 + margin
    hw = b[:, 4] / 2 + margin
    dx = b[:, 0] - sx
    dy = b[:, 1] - sy
    rho = np.hypot(dx, dy)
    half_diag = np.hypot(hl, hw)
    c, s = np.cos(b[:, 2]), np.sin(b[:, 2])
    # sensor in box frame
    ox = -(dx * c + dy * s)
    oy = -(-dx * s + dy * c)
    inside = (np.abs(ox) <= hl) & (np.abs(oy) <= hw)
    keep = ~inside  # a box around the sensor would blind it entirely: ignore it
    if not keep.any():
        return hit
    bw = 2 * math.pi / n_bins
    centre = np.arctan2(dy, dx)
    span = np.where(rho > half_diag, np.arcsin(np.clip(half_diag / np.maximum(rho, 1e-9), 0, 1)), math.pi)
    first = np.floor((centre - span + math.pi) / bw).astype(np.int64)
    last = np.floor((centre + span + math.pi) / bw).astype(np.int64)
    count = np.minimum(last - first + 1, n_bins)
    count[~keep] = 0
    total = int(count.sum())
    if total == 0:
        return hit
    idx = np.repeat(np.arange(len(b)), count)
    starts = np.cumsum(count) - count
    bins = (np.repeat(first, count) + np.arange(total) - np.repeat(starts, count)) % n_bins
    a = table.bin_angle[bins] - b[idx, 2]
    ddx = np.cos(a)
    ddy = np.sin(a)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx1 = (-hl[idx] - ox[idx]) / ddx
        tx2 = (hl[idx] - ox[idx]) / ddx
        ty1 = (-hw[idx] - oy[idx]) / ddy
        ty2 = (hw[idx] - oy[idx]) / ddy
    # rays parallel to a slab: inside it -> (-inf, inf), outside -> empty
    par_x = ddx == 0
    par_y = ddy == 0
    inx = np.abs(ox[idx]) <= hl[idx]
    iny = np.abs(oy[idx]) <= hw[idx]
    txmin = np.where(par_x, np.where(inx, -np.inf, np.inf), np.minimum(tx1, tx2))
    txmax = np.where(par_x, np.where(inx, np.inf, -np.inf), np.maximum(tx1, tx2))
    tymin = np.where(par_y, np.where(iny, -np.inf, np.inf), np.minimum(ty1, ty2))
    tymax = np.where(par_y, np.where(iny, np.inf, -np.inf), np.maximum(ty1, ty2))
    tmin = np.maximum(txmin, tymin)
    tmax = np.minimum(txmax, tymax)
    ok = (tmax >= tmin) & (tmax >= 0)
    d = np.where(ok, np.maximum(tmin, 0.0), np.inf) / res
    np.minimum.at(hit, bins, d)
    return hit


def _static_first_hit(table: PolarTable, crop: np.ndarray) -> np.ndarray:
    """First-hit distance (cells) per bin to a static occluder window (full (2R+1)² size).

    The occluder cell itself is not visible: the hit distance is half a cell before it.
    """
    polar = cv2.remap(crop, table.polar_map[0], table.polar_map[1], cv2.INTER_NEAREST)
    polar[:, 0] = 0  # a sensor standing in an occluder cell is not blinded by it
    any_hit = polar.any(axis=1)
    first = np.argmax(polar, axis=1).astype(np.float64) - 0.5
    return np.where(any_hit, first, np.inf)


def _cells_two_margins(
    spec: GridSpec, objects: np.ndarray, ego: np.ndarray, margin: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells of the objects (dilated by ``margin``) and of the ego box (not dilated): the ego
    index is ``len(objects)``."""
    if margin == 0.0:
        return box_cells(spec, np.concatenate([objects, ego]))
    r, c, i = box_cells(spec, objects, margin)
    er, ec, _ = box_cells(spec, ego)
    return np.concatenate([r, er]), np.concatenate([c, ec]), np.concatenate([i, np.full(len(er), len(objects))])


def _sensor_world(pose: np.ndarray, sensor: Sensor) -> tuple[float, float, float]:
    x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(yaw), math.sin(yaw)
    return (
        x + c * sensor.mount_x - s * sensor.mount_y,
        y + s * sensor.mount_x + c * sensor.mount_y,
        yaw + sensor.mount_yaw,
    )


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
    res = spec.resolution
    objects = np.asarray(objects, dtype=np.float64).reshape(-1, 5)
    n_obj = len(objects)
    # window of the agent = union of its sensors' windows, clipped to the grid
    geo = []
    for sensor in sensors:
        sx, sy, syaw = _sensor_world(pose, sensor)
        radius = max(1, int(math.ceil(sensor.range / res)))
        sr, sc = spec.world_to_cell(sx, sy)
        geo.append((sensor, sx, sy, syaw, radius, int(sr), int(sc)))
    if ego_size is not None:
        ego_box = np.array([[pose[0], pose[1], pose[2], ego_size[0], ego_size[1]]], dtype=np.float64)
        a_rows, a_cols, a_idx = _cells_two_margins(spec, objects, ego_box, margin)
    else:
        a_rows, a_cols, a_idx = box_cells(spec, objects, margin)
    is_ego = a_idx == n_obj
    e_rows, e_cols = a_rows[is_ego], a_cols[is_ego]
    o_rows, o_cols, o_idx = a_rows[~is_ego], a_cols[~is_ego], a_idx[~is_ego]
    lo_r = [g[5] - g[4] for g in geo] + ([int(e_rows.min())] if len(e_rows) else [])
    hi_r = [g[5] + g[4] + 1 for g in geo] + ([int(e_rows.max()) + 1] if len(e_rows) else [])
    lo_c = [g[6] - g[4] for g in geo] + ([int(e_cols.min())] if len(e_cols) else [])
    hi_c = [g[6] + g[4] + 1 for g in geo] + ([int(e_cols.max()) + 1] if len(e_cols) else [])
    if lo_r:
        r0, r1 = max(0, min(lo_r)), min(spec.height, max(hi_r))
        c0, c1 = max(0, min(lo_c)), min(spec.width, max(hi_c))
    else:
        r0 = r1 = c0 = c1 = 0
    r1 = max(r1, r0)
    c1 = max(c1, c0)
    vis = np.zeros((r1 - r0, c1 - c0), dtype=bool)
    covered = np.zeros(len(o_rows), dtype=bool)

    for sensor, sx, sy, syaw, radius, sr, sc in geo:
        table = polar_table(radius, bin_scale)
        # sensor position snapped to its cell centre (see module docstring)
        cx, cy = spec.cell_centre(sr, sc)
        cx, cy = float(cx), float(cy)
        cap = np.full(table.n_bins, sensor.range / res, dtype=np.float64)
        if sensor.fov < 2 * math.pi - 1e-9:
            off = np.abs(_wrap(table.bin_angle - syaw))
            cap[off > sensor.fov / 2] = -1.0
        # window of this sensor in grid and in table coordinates
        wr0, wr1 = max(0, sr - radius), min(spec.height, sr + radius + 1)
        wc0, wc1 = max(0, sc - radius), min(spec.width, sc + radius + 1)
        if wr1 <= wr0 or wc1 <= wc0:
            continue
        tr0, tc0 = wr0 - (sr - radius), wc0 - (sc - radius)
        tsl = (slice(tr0, tr0 + wr1 - wr0), slice(tc0, tc0 + wc1 - wc0))
        static_crop = None
        if static is not None:
            static_crop = static[wr0:wr1, wc0:wc1]
            full = np.zeros(table.dist.shape, dtype=np.uint8)
            full[tsl] = static_crop
            cap = np.minimum(cap, _static_first_hit(table, full))
        hit = np.minimum(cap, _box_first_hit(table, cx, cy, objects, margin, res))
        v = table.dist[tsl] <= hit.astype(np.float32).take(table.bin_index[tsl])
        if static_crop is not None:
            v &= ~static_crop.astype(bool)
        vis[wr0 - r0 : wr1 - r0, wc0 - c0 : wc1 - c0] |= v
        if len(o_rows):
            # coverage of claimed footprint cells: range, sector, static map; not other objects
            lr = o_rows - (sr - radius)
            lc = o_cols - (sc - radius)
            inwin = (lr >= 0) & (lr < 2 * radius + 1) & (lc >= 0) & (lc < 2 * radius + 1)
            lr, lc = lr[inwin], lc[inwin]
            covered[inwin] |= table.dist[lr, lc] <= cap[table.bin_index[lr, lc]]

    labels = vis.view(np.uint8)
    occ_r = np.concatenate([o_rows[covered], e_rows])
    occ_c = np.concatenate([o_cols[covered], e_cols])
    h, w = labels.shape
    inw = (occ_r >= r0) & (occ_r < r0 + h) & (occ_c >= c0) & (occ_c < c0 + w)
    occ_r, occ_c = occ_r[inw], occ_c[inw]
    labels[occ_r - r0, occ_c - c0] = VISIBLE_OCCUPIED
    obj_cells = np.bincount(o_idx, minlength=n_obj).astype(np.int64)
    obj_cov = np.bincount(o_idx, weights=covered, minlength=n_obj).astype(np.int64)
    return AgentView(
        station_id=station_id,
        r0=r0,
        c0=c0,
        labels=labels,
        occ_rows=occ_r,
        occ_cols=occ_c,
        ego_rows=e_rows,
        ego_cols=e_cols,
        obj_cells=obj_cells,
        obj_covered=obj_cov,
        obj_cell_rows=o_rows,
        obj_cell_cols=o_cols,
        obj_cell_index=o_idx,
    )
