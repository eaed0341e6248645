"""The sparse geometry of all agents' views of one step, batched (see ``fov``).

Every agent's boxes (objects, dilated, and its own footprint) and the cells they cover, every
sensor's place on the grid and per-bin range cap, the first hit along each bin on the agent's
own objects, and which claimed cells a sensor covers: vectorised over all agents together, so
per-call overheads are paid once per step. Elementwise per agent: a subset of the agents gives
the same values for them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cp_schemas.geometry.boxes import box_cells
from cp_schemas.geometry.grid import GridSpec

from .rays import PolarTable, pair_first_hits, polar_table, static_first_hit, wrap_angle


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
class ViewRequest:
    """Inputs of one agent for ``compute_views``: its estimated pose (x, y, yaw), its sensors,
    its perceived boxes (n, 5) = [x, y, yaw, length, width] and its size (None: no footprint)."""

    station_id: int
    pose: np.ndarray
    sensors: list[Sensor]
    objects: np.ndarray
    ego_size: tuple[float, float] | None = None


def _sensor_world(pose: np.ndarray, sensor: Sensor) -> tuple[float, float, float]:
    x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(yaw), math.sin(yaw)
    return (
        x + c * sensor.mount_x - s * sensor.mount_y,
        y + s * sensor.mount_x + c * sensor.mount_y,
        yaw + sensor.mount_yaw,
    )


@dataclass
class GatheredBoxes:
    """Every agent's boxes (its objects, dilated, then its ego box) and the cells they cover."""

    boxes: np.ndarray
    owner: np.ndarray
    marg: np.ndarray
    ego_box: np.ndarray
    obj_start: np.ndarray
    n_obj: np.ndarray
    c_rows: np.ndarray
    c_cols: np.ndarray
    c_box: np.ndarray
    cpb: np.ndarray  # cells per box
    cell_bounds: np.ndarray  # per agent: its range of the cell arrays
    c_ego: np.ndarray  # per cell: of an ego box


def gather_boxes(spec: GridSpec, requests: list[ViewRequest], margin: float) -> GatheredBoxes:
    k_agents = len(requests)
    # each agent's objects, then its own footprint (if it has one), agent after agent
    objs = [np.asarray(q.objects, dtype=np.float64).reshape(-1, 5) for q in requests]
    n_obj = np.array([len(o) for o in objs], dtype=np.int64)
    has_ego = np.array([q.ego_size is not None for q in requests], dtype=bool)
    per = n_obj + has_ego
    obj_start = np.cumsum(per) - per
    ego_box = np.zeros(int(per.sum()), dtype=bool)
    ego_box[(obj_start + n_obj)[has_ego]] = True
    boxes = np.empty((len(ego_box), 5), dtype=np.float64)
    if objs:
        boxes[~ego_box] = np.concatenate(objs)
    boxes[ego_box] = np.array(
        [[q.pose[0], q.pose[1], q.pose[2], q.ego_size[0], q.ego_size[1]] for q in requests if q.ego_size is not None],
        dtype=np.float64,
    ).reshape(-1, 5)
    b_owner = np.repeat(np.arange(k_agents, dtype=np.int64), per)
    b_marg = np.where(ego_box, 0.0, float(margin))
    c_rows, c_cols, c_box = box_cells(spec, boxes, b_marg)
    # cells come grouped by box and boxes by agent: per-box / per-agent ranges of the cell
    # arrays replace per-cell gathers (sequential repeats are much cheaper than gathers)
    cpb = np.diff(np.searchsorted(c_box, np.arange(len(boxes) + 1)))  # c_box is ascending
    cell_start = np.concatenate([[0], np.cumsum(cpb)])
    agent_box0 = np.searchsorted(b_owner, np.arange(k_agents + 1))
    return GatheredBoxes(
        boxes,
        b_owner,
        b_marg,
        ego_box,
        obj_start,
        n_obj,
        c_rows,
        c_cols,
        c_box,
        cpb,
        cell_start[agent_box0],
        np.repeat(ego_box, cpb),
    )


@dataclass
class GatheredSensors:
    """Every agent's sensors: where each sits on the grid and its per-bin range cap."""

    agent: np.ndarray
    geo: list[tuple[Sensor, float, int, int, int]]  # (sensor, world yaw, radius in cells, row, col)
    tables: list[PolarTable]
    nb: np.ndarray  # bins per sensor
    off: np.ndarray  # first bin of each sensor in the flat bin arrays
    sr: np.ndarray
    sc: np.ndarray
    sx: np.ndarray
    sy: np.ndarray
    range_m: np.ndarray
    bin_angle: np.ndarray
    cap: np.ndarray  # per bin: range in cells, -1 outside the sector, shortened by the static map


def gather_sensors(
    spec: GridSpec, requests: list[ViewRequest], static: np.ndarray | None, bin_scale: float
) -> GatheredSensors:
    res = spec.resolution
    s_agent, s_geo, tables = [], [], []
    for k, q in enumerate(requests):
        for sensor in q.sensors:
            sxw, syw, syaw = _sensor_world(q.pose, sensor)
            radius = max(1, int(math.ceil(sensor.range / res)))
            sr, sc = (int(v) for v in spec.world_to_cell(sxw, syw))
            s_agent.append(k)
            s_geo.append((sensor, syaw, radius, sr, sc))
            tables.append(polar_table(radius, bin_scale))
    s_agent_a = np.array(s_agent, dtype=np.int64)
    nb_s = np.array([t.n_bins for t in tables], dtype=np.int64)
    off_s = np.cumsum(nb_s) - nb_s
    sr_a = np.array([g[3] for g in s_geo], dtype=np.int64)
    sc_a = np.array([g[4] for g in s_geo], dtype=np.int64)
    # sensor snapped to its cell centre (see module docstring)
    sx_a, sy_a = spec.cell_centre(sr_a, sc_a)
    range_a = np.array([g[0].range for g in s_geo], dtype=np.float64)
    bin_angle = np.concatenate([t.bin_angle for t in tables]) if tables else np.zeros(0)
    cap = np.repeat(range_a / res, nb_s)
    for i, (sensor, syaw, radius, sr, sc) in enumerate(s_geo):
        sl = slice(off_s[i], off_s[i] + nb_s[i])
        if sensor.fov < 2 * math.pi - 1e-9:
            cap[sl][np.abs(wrap_angle(bin_angle[sl] - syaw)) > sensor.fov / 2] = -1.0
        if static is not None:
            t = tables[i]
            wr0, wr1 = max(0, sr - radius), min(spec.height, sr + radius + 1)
            wc0, wc1 = max(0, sc - radius), min(spec.width, sc + radius + 1)
            if wr1 > wr0 and wc1 > wc0:
                full = np.zeros(t.dist.shape, dtype=np.uint8)
                tr0, tc0 = wr0 - (sr - radius), wc0 - (sc - radius)
                full[tr0 : tr0 + wr1 - wr0, tc0 : tc0 + wc1 - wc0] = static[wr0:wr1, wc0:wc1]
                cap[sl] = np.minimum(cap[sl], static_first_hit(t, full))
    return GatheredSensors(s_agent_a, s_geo, tables, nb_s, off_s, sr_a, sc_a, sx_a, sy_a, range_a, bin_angle, cap)


def object_first_hits(
    sn: GatheredSensors, b: GatheredBoxes, res: float, no_static: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Per bin the first hit on one of the sensor's own agent's objects (the cap where none),
    and per box whether it lies wholly inside an all-round sensor's range (no static map)."""
    n_s = len(sn.geo)
    hit = sn.cap.copy()
    cnt = b.n_obj[sn.agent] if n_s else np.zeros(0, np.int64)
    total = int(cnt.sum())
    box_full = np.zeros(len(b.boxes), dtype=bool)
    if not total:
        return hit, box_full
    p_s = np.repeat(np.arange(n_s), cnt)
    p_b = np.repeat(b.obj_start[sn.agent], cnt) + np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    pair_first_hits(hit, sn.bin_angle, sn.off[p_s], sn.nb[p_s], sn.sx[p_s], sn.sy[p_s], b.boxes[p_b], b.marg[p_b], res)
    # boxes entirely inside an all-round sensor's range with no static map: fully covered
    if no_static:
        full_fov = np.array([g[0].fov >= 2 * math.pi - 1e-9 for g in sn.geo])[p_s]
        bb = b.boxes[p_b]
        reach = (
            np.hypot(bb[:, 0] - sn.sx[p_s], bb[:, 1] - sn.sy[p_s]) + np.hypot(bb[:, 3] / 2, bb[:, 4] / 2) + b.marg[p_b]
        )
        ok = full_fov & (reach + res <= sn.range_m[p_s])
        box_full[p_b[ok]] = True
    return hit, box_full


def object_coverage(
    sn: GatheredSensors, b: GatheredBoxes, box_full: np.ndarray, k_agents: int
) -> tuple[np.ndarray, np.ndarray]:
    """Which claimed object cells the owner's sensors cover (range, sector, static map; other
    objects do not hide them), with the ego cells: the cells labelled occupied; and per box
    how many of its cells are covered."""
    covered = np.repeat(box_full & ~b.ego_box, b.cpb)
    todo = np.flatnonzero(np.repeat(~box_full & ~b.ego_box, b.cpb))
    part_cells = np.zeros(0, dtype=np.int64)
    if len(todo) and len(sn.geo):
        # pairs (cell, sensor of its owner)
        s_bounds = np.searchsorted(sn.agent, np.arange(k_agents + 1))
        own = b.owner[b.c_box[todo]]
        ns = s_bounds[own + 1] - s_bounds[own]
        tot = int(ns.sum())
        q_cell = np.repeat(todo, ns)
        q_s = np.repeat(s_bounds[own], ns) + np.arange(tot) - np.repeat(np.cumsum(ns) - ns, ns)
        dr = (b.c_rows[q_cell] - sn.sr[q_s]).astype(np.float64)
        dc = (b.c_cols[q_cell] - sn.sc[q_s]).astype(np.float64)
        dist = np.hypot(dc, dr).astype(np.float32)
        bins = (np.floor((np.arctan2(dr, dc) + math.pi) / (2 * math.pi) * sn.nb[q_s]).astype(np.int64)) % sn.nb[q_s]
        cov_q = dist <= sn.cap[sn.off[q_s] + bins].astype(np.float32)
        part = np.zeros(len(b.c_rows), dtype=bool)  # a cell covered by any of its owner's sensors
        part[q_cell[cov_q]] = True
        covered |= part
        part_cells = np.flatnonzero(part)
    occupied = covered | b.c_ego
    obj_cov_all = np.where(box_full, b.cpb, 0)
    if len(part_cells):
        obj_cov_all = obj_cov_all + np.bincount(b.c_box[part_cells], minlength=len(b.boxes))
    return occupied, obj_cov_all
