"""Virtual sensors: what one connected vehicle perceives, from arrays only (no SUMO here).

Per agent and step:

1. Candidates: every other vehicle whose footprint may reach into the sensor range.
2. Sample points per candidate: its centre and four corners. A point is *seen* when it is in
   range, inside the FoV sector, and the straight segment sensor -> point crosses no
   occluder edge: static polygons (buildings, the island) and the footprints of the other
   vehicles (not the target's own outline, not the ego's). One (rays x edges) array test.
3. A candidate is detectable when at least ``min_visible_fraction`` of its sample points are
   seen; it is then detected with probability ``p_detect``.
4. The measurement: the true state, placed with the agent's own localization error (an
   agent measures relative to itself and reports in the map frame through its own
   believed pose), plus Gaussian noise on position, velocity and yaw.
5. False positives: Poisson(``fp_rate``) per step, uniform over the FoV sector.
6. The ego report: true centre pose + N(0, loc_std) + bias (white per step, or a Gauss-Markov
   drift with correlation time ``loc_tau_s``); yaw and speed noise.

Every agent has its own ``np.random.Generator`` seeded from (seed, station_id), so adding or
removing an agent does not change the draws of another.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .conversions import wrap_angle

if TYPE_CHECKING:
    from .occluder_types import Classification
from .geometry import boxes_edges, footprint_corners, polygon_edges, segments_blocked
from .state import FP_ID_BASE, FP_ID_SPAN

__all__ = [
    "SensorConfig",
    "Occluders",
    "SensorScene",
    "AgentObservation",
    "VirtualSensor",
    "visible_fraction",
    "OBJECT_COLUMNS",
    "EGO_COLUMNS",
]

OBJECT_COLUMNS = ("x", "y", "vx", "vy", "yaw", "length", "width", "existence_conf")
EGO_COLUMNS = ("x", "y", "yaw", "vx", "vy", "yaw_rate", "length", "width", "pos_std")
MAX_OBJECTS = 255  # ETSI perceived-object container limit


class SensorConfig(BaseModel):
    """One agent's virtual sensor and self-localization model."""

    model_config = ConfigDict(extra="forbid")

    fov_deg: float = Field(360.0, gt=0.0, le=360.0, description="sensor opening angle")
    range_m: float = Field(50.0, gt=0.0, le=1000.0)
    mount_x: float = Field(0.0, description="sensor position, vehicle frame, forward of centre (m)")
    mount_y: float = Field(0.0, description="sensor position, vehicle frame, left of centre (m)")
    mount_yaw: float = Field(0.0, description="sensor boresight relative to the heading (rad)")
    p_detect: float = Field(0.95, ge=0.0, le=1.0, description="detection probability when visible")
    min_visible_fraction: float = Field(
        0.4, ge=0.0, le=1.0, description="share of sample points (centre+corners) that must be seen"
    )
    vehicle_occlusion: bool = True
    static_occlusion: bool = True
    pos_std: float = Field(0.2, ge=0.0, description="object position noise sigma (m)")
    vel_std: float = Field(0.3, ge=0.0, description="object velocity noise sigma (m/s)")
    yaw_std: float = Field(0.05, ge=0.0, description="object yaw noise sigma (rad)")
    size_std: float = Field(0.0, ge=0.0, description="object length/width noise sigma (m)")
    fp_rate: float = Field(0.0, ge=0.0, description="mean false positives per step (Poisson)")
    fp_conf: tuple[float, float] = (0.3, 0.7)
    loc_std: float = Field(0.0, ge=0.0, description="ego position noise sigma (m): paper 0, 0.5, 1, 1.5, 2")
    loc_tau_s: float = Field(
        0.0,
        ge=0.0,
        description="ego position error correlation time (s): 0 = white "
        "per step; > 0 = first-order Gauss-Markov (GNSS-like drift), same sigma",
    )
    loc_bias_x: float = 0.0
    loc_bias_y: float = 0.0
    loc_yaw_std: float = Field(0.0, ge=0.0, description="ego yaw noise sigma (rad)")
    speed_std: float = Field(0.0, ge=0.0, description="ego velocity noise sigma (m/s)")
    objects_follow_ego_error: bool = Field(True, description="place objects through the agent's believed (noisy) pose")


class Occluders:
    """Static occluder polygons plus their edges as one (E, 4) array."""

    def __init__(self, polygons=(), ids=None) -> None:
        self.polygons = [np.asarray(p, dtype=float).reshape(-1, 2) for p in polygons]
        self.ids = list(ids) if ids is not None else [f"occluder_{i}" for i in range(len(self.polygons))]
        # edges of counter-clockwise outlines, so that back faces can be culled per sensor
        self.edges = polygon_edges([p if _signed_area(p) >= 0 else p[::-1] for p in self.polygons])
        # occluder_types.Classification when built from a scenario's polygons
        self.classification: Classification | None = None

    def __len__(self) -> int:
        return len(self.polygons)

    def edges_near(self, x: float, y: float, r: float) -> np.ndarray:
        """Edges whose distance to (x, y) is at most r."""
        e = self.edges
        if len(e) == 0:
            return e
        p0, d = e[:, :2], e[:, 2:] - e[:, :2]
        q = np.array([x, y]) - p0
        dd = np.einsum("ij,ij->i", d, d)
        t = np.clip(np.einsum("ij,ij->i", q, d) / np.maximum(dd, 1e-12), 0.0, 1.0)
        closest = p0 + t[:, None] * d
        dist2 = np.sum((closest - np.array([x, y])) ** 2, axis=1)
        return e[dist2 <= r * r]


def _signed_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _front_facing(edges: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Edges of CCW outlines whose outer side faces the sensor. A sight line that crosses a
    closed outline enters through such an edge, so the others need no test (exact)."""
    return ((edges[:, 2] - edges[:, 0]) * (sy - edges[:, 1]) - (edges[:, 3] - edges[:, 1]) * (sx - edges[:, 0])) < 0.0


def _sample_points(v: np.ndarray) -> np.ndarray:
    """(k, 5, 2): centre + 4 corners of each vehicle in the table v."""
    corners = footprint_corners(v["x"], v["y"], v["yaw"], v["length"], v["width"])
    centre = np.stack([v["x"], v["y"]], axis=-1)[:, None, :]
    return np.concatenate([centre, corners], axis=1)


def visible_fraction(
    sensor_xy,
    heading: float,
    fov_deg: float,
    range_m: float,
    targets: np.ndarray,
    occluding: np.ndarray,
    static_edges: np.ndarray,
    target_rows_in_occluding: np.ndarray | None = None,
) -> np.ndarray:
    """Share of each target's sample points (centre + corners) seen from the sensor.

    targets / occluding: vehicle tables (structured arrays). ``target_rows_in_occluding[i]``
    is the row of target i in ``occluding`` (its own outline is not tested), -1 if absent.
    """
    k = len(targets)
    if k == 0:
        return np.zeros(0)
    sx, sy = float(sensor_xy[0]), float(sensor_xy[1])
    pts = _sample_points(targets)  # (k, 5, 2)
    rel = pts - np.array([sx, sy])
    dist = np.hypot(rel[..., 0], rel[..., 1])
    ok = dist <= range_m
    if fov_deg < 360.0:
        bearing = np.arctan2(rel[..., 1], rel[..., 0])
        ok &= np.abs(wrap_angle(bearing - heading)) <= np.radians(fov_deg) / 2.0
    flat = pts.reshape(-1, 2)
    owner_ray = np.repeat(np.arange(k), pts.shape[1])  # (M,)
    veh_edges = np.zeros((0, 4))
    owner_edge = np.zeros(0, dtype=np.int64)
    if len(occluding):
        corners = footprint_corners(
            occluding["x"], occluding["y"], occluding["yaw"], occluding["length"], occluding["width"]
        )
        veh_edges = boxes_edges(corners).reshape(-1, 4)
        owner_edge = np.repeat(np.arange(len(occluding)), 4)
    edges = np.concatenate([static_edges.reshape(-1, 4), veh_edges], axis=0)
    ignore = None
    if len(veh_edges) and target_rows_in_occluding is not None:
        own = np.asarray(target_rows_in_occluding)[owner_ray]  # (M,)
        ign_v = own[:, None] == owner_edge[None, :]  # (M, Ev)
        ignore = np.concatenate([np.zeros((len(flat), len(static_edges)), dtype=bool), ign_v], axis=1)
    cand = ok.reshape(-1)
    blocked = np.zeros(len(flat), dtype=bool)
    if cand.any() and len(edges):
        idx = np.flatnonzero(cand)
        blocked[idx] = segments_blocked((sx, sy), flat[idx], edges, None if ignore is None else ignore[idx])
    seen = cand & ~blocked
    return seen.reshape(k, -1).mean(axis=1)


class SensorScene:
    """Per-step geometry shared by all agents: built once per step from the vehicle table,
    so each agent only indexes into it (corners, outlines, sample points)."""

    def __init__(self, vehicles: np.ndarray) -> None:
        self.vehicles = vehicles
        self.x = np.ascontiguousarray(vehicles["x"], dtype=float)
        self.y = np.ascontiguousarray(vehicles["y"], dtype=float)
        self.yaw = np.ascontiguousarray(vehicles["yaw"], dtype=float)
        self.length = np.ascontiguousarray(vehicles["length"], dtype=float)
        self.width = np.ascontiguousarray(vehicles["width"], dtype=float)
        self.vx = np.ascontiguousarray(vehicles["vx"], dtype=float)
        self.vy = np.ascontiguousarray(vehicles["vy"], dtype=float)
        self.uid = np.ascontiguousarray(vehicles["uid"], dtype=np.int64)
        self.half_diag = 0.5 * np.hypot(self.length, self.width)
        corners = footprint_corners(self.x, self.y, self.yaw, self.length, self.width)  # (n, 4, 2)
        self.points = np.concatenate([np.stack([self.x, self.y], axis=-1)[:, None, :], corners], axis=1)
        self.edges = boxes_edges(corners)  # (n, 4, 4)

    def __len__(self) -> int:
        return len(self.x)


def _visible_in_scene(
    scene: SensorScene,
    sx: float,
    sy: float,
    heading: float,
    fov_deg: float,
    range_m: float,
    cand: np.ndarray,
    occ: np.ndarray,
    static_edges: np.ndarray,
) -> np.ndarray:
    """visible_fraction on a SensorScene: targets ``cand`` (rows), occluding vehicles ``occ``."""
    k = len(cand)
    if k == 0:
        return np.zeros(0)
    pts = scene.points[cand]  # (k, 5, 2)
    rel = pts - np.array([sx, sy])
    ok = np.einsum("kpi,kpi->kp", rel, rel) <= range_m * range_m
    if fov_deg < 360.0:
        bearing = np.arctan2(rel[..., 1], rel[..., 0])
        ok &= np.abs(wrap_angle(bearing - heading)) <= np.radians(fov_deg) / 2.0
    P = pts.shape[1]
    flat = pts.reshape(-1, 2)
    veh_edges = scene.edges[occ].reshape(-1, 4)
    owner_edge = np.repeat(np.arange(len(occ)), 4)
    keep = _front_facing(veh_edges, sx, sy)
    veh_edges, owner_edge = veh_edges[keep], owner_edge[keep]
    if len(static_edges):
        static_edges = static_edges[_front_facing(static_edges, sx, sy)]
    edges = np.concatenate([static_edges, veh_edges], axis=0) if len(static_edges) else veh_edges
    cflat = ok.reshape(-1)
    if not cflat.any() or len(edges) == 0:
        return ok.mean(axis=1)
    idx = np.flatnonzero(cflat)
    ray_owner = edge_owner = None
    if len(veh_edges):
        # the target's own outline is not an occluder: rows of cand inside occ
        pos = np.searchsorted(occ, cand)
        pos_c = np.minimum(pos, len(occ) - 1)
        own = np.where(occ[pos_c] == cand, pos_c, -2)  # (k,)
        ray_owner = np.repeat(own, P)[idx]  # (M,)
        edge_owner = np.concatenate([np.full(len(edges) - len(veh_edges), -1), owner_edge])
    blocked = segments_blocked((sx, sy), flat[idx], edges, ray_owner=ray_owner, edge_owner=edge_owner)
    seen = cflat.copy()
    seen[idx] = ~blocked
    return seen.reshape(k, P).mean(axis=1)


@dataclass
class AgentObservation:
    """One agent's view of one step (arrays; the wire model is built from this)."""

    station_id: int
    vehicle_id: str
    time_ns: int
    ego: np.ndarray  # (9,) EGO_COLUMNS (reported, i.e. noisy)
    ego_std: dict  # x_std, y_std, yaw_std, speed_std
    sensor: SensorConfig
    objects: np.ndarray  # (n, 8) OBJECT_COLUMNS
    object_ids: np.ndarray  # (n,) int64
    truth_ids: list = field(default_factory=list)  # SUMO id per object, '' for false positives
    visible: np.ndarray = field(default_factory=lambda: np.zeros(0))  # visible fraction per object
    ego_true: np.ndarray = field(default_factory=lambda: np.zeros(9))

    @property
    def n_objects(self) -> int:
        return len(self.objects)

    @property
    def n_false_positives(self) -> int:
        return int(sum(1 for t in self.truth_ids if t == ""))


@dataclass(frozen=True)
class _EgoReport:
    """One step's ego self-report and the truth it was drawn from."""

    reported: np.ndarray  # [x, y, yaw, vx, vy, yaw_rate, length, width, loc_std]
    true: np.ndarray
    x: float
    y: float
    dyaw: float
    x_true: float
    y_true: float


class VirtualSensor:
    """The virtual sensor + localization model of one connected vehicle."""

    def __init__(self, station_id: int, config: SensorConfig | None = None, seed: int = 0) -> None:
        self.station_id = int(station_id)
        self.config = config or SensorConfig()
        self.rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, self.station_id])
        self._fp_counter = 0
        self._loc_err: np.ndarray | None = None  # Gauss-Markov state (unit variance)
        self._loc_t: int | None = None

    # ------------------------------------------------------------------------------
    def sensor_pose(self, ego_row) -> tuple[float, float, float]:
        c = self.config
        yaw = float(ego_row["yaw"])
        sx = float(ego_row["x"]) + c.mount_x * np.cos(yaw) - c.mount_y * np.sin(yaw)
        sy = float(ego_row["y"]) + c.mount_x * np.sin(yaw) + c.mount_y * np.cos(yaw)
        return sx, sy, float(wrap_angle(yaw + c.mount_yaw))

    def observe(self, vehicles, ego_index: int, occluders: Occluders | None, time_ns: int = 0) -> AgentObservation:
        """Observe the world from row ``ego_index``. ``vehicles`` is the vehicle table or a
        ``SensorScene`` built from it (build one per step when many agents observe).

        The random draws happen in one fixed order (detection, ego report, object noise, false
        positives), so a seed gives the same observation whatever else changes."""
        scene = vehicles if isinstance(vehicles, SensorScene) else SensorScene(vehicles)
        vehicles = scene.vehicles
        c = self.config
        ego = vehicles[ego_index]
        sx, sy, heading = self.sensor_pose(ego)
        det_idx, vis = self._detect(scene, ego_index, occluders, sx, sy, heading)
        report = self._ego_report(ego, time_ns)
        objs = self._true_positives(scene, det_idx, vis, report)
        ids = scene.uid[det_idx]
        truth_ids = [str(s) for s in vehicles[det_idx]["id"]]
        fp = self._false_positives(sx, sy, heading)
        if fp is not None:
            fp_objs, fp_ids = fp
            objs = np.concatenate([objs, fp_objs], axis=0)
            ids = np.concatenate([ids, fp_ids])
            truth_ids += [""] * len(fp_objs)
            vis = np.concatenate([vis, np.zeros(len(fp_objs))])
        if len(objs) > MAX_OBJECTS:  # keep the nearest
            keep = np.argsort(np.hypot(objs[:, 0] - report.x, objs[:, 1] - report.y), kind="stable")[:MAX_OBJECTS]
            keep.sort()
            objs, ids, vis = objs[keep], ids[keep], vis[keep]
            truth_ids = [truth_ids[i] for i in keep]
        return AgentObservation(
            station_id=self.station_id,
            vehicle_id=str(ego["id"]),
            time_ns=int(time_ns),
            ego=report.reported,
            ego_std={"x_std": c.loc_std, "y_std": c.loc_std, "yaw_std": c.loc_yaw_std, "speed_std": c.speed_std},
            sensor=c,
            objects=objs,
            object_ids=ids,
            truth_ids=truth_ids,
            visible=vis,
            ego_true=report.true,
        )

    def _detect(
        self, scene: SensorScene, ego_index: int, occluders: Occluders | None, sx: float, sy: float, heading: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Rows detected this step and their visible fractions: in range, visible enough, and
        passing the detection draw."""
        c = self.config
        d2 = (scene.x - sx) ** 2 + (scene.y - sy) ** 2
        reach = c.range_m + scene.half_diag
        near = d2 <= reach * reach
        near[ego_index] = False
        cand_idx = np.flatnonzero(near)
        occ_idx = cand_idx if c.vehicle_occlusion else np.zeros(0, dtype=np.int64)
        static = np.zeros((0, 4))
        if occluders is not None and c.static_occlusion:
            static = occluders.edges if len(occluders.edges) <= 256 else occluders.edges_near(sx, sy, c.range_m)
        frac = _visible_in_scene(scene, sx, sy, heading, c.fov_deg, c.range_m, cand_idx, occ_idx, static)
        u = self.rng.random(len(cand_idx))
        det = (frac >= max(c.min_visible_fraction, 1e-9)) & (u < c.p_detect)
        return cand_idx[det], frac[det]

    def _ego_report(self, ego: np.void, time_ns: int) -> _EgoReport:
        """The ego's self-report: localization noise (optionally correlated over ``loc_tau_s``)
        plus bias, heading and speed noise."""
        c = self.config
        ex_true, ey_true, eyaw_true = float(ego["x"]), float(ego["y"]), float(ego["yaw"])
        nz = self.rng.standard_normal(5)
        err = nz[:2]
        if c.loc_tau_s > 0.0:
            if self._loc_err is not None and self._loc_t is not None:
                a = float(np.exp(-max(int(time_ns) - self._loc_t, 0) / 1e9 / c.loc_tau_s))
                err = a * self._loc_err + np.sqrt(1.0 - a * a) * nz[:2]
            self._loc_err, self._loc_t = err, int(time_ns)
        ex = ex_true + c.loc_std * err[0] + c.loc_bias_x
        ey = ey_true + c.loc_std * err[1] + c.loc_bias_y
        dyaw = c.loc_yaw_std * nz[2]
        eyaw = float(wrap_angle(eyaw_true + dyaw))
        evx = float(ego["vx"]) + c.speed_std * nz[3]
        evy = float(ego["vy"]) + c.speed_std * nz[4]
        reported = np.array(
            [ex, ey, eyaw, evx, evy, float(ego["yaw_rate"]), float(ego["length"]), float(ego["width"]), c.loc_std],
            dtype=float,
        )
        true = np.array(
            [
                ex_true,
                ey_true,
                eyaw_true,
                float(ego["vx"]),
                float(ego["vy"]),
                float(ego["yaw_rate"]),
                float(ego["length"]),
                float(ego["width"]),
                0.0,
            ]
        )
        return _EgoReport(reported, true, ex, ey, dyaw, ex_true, ey_true)

    def _true_positives(
        self, scene: SensorScene, det_idx: np.ndarray, vis: np.ndarray, report: _EgoReport
    ) -> np.ndarray:
        """``(n, 8)`` reported objects of the detected rows: measurement noise, and the ego's
        own pose error carried over when objects are reported relative to the ego."""
        c = self.config
        px, py = scene.x[det_idx], scene.y[det_idx]
        vx, vy = scene.vx[det_idx], scene.vy[det_idx]
        oyaw = scene.yaw[det_idx]
        if c.objects_follow_ego_error:
            cs, sn = np.cos(report.dyaw), np.sin(report.dyaw)
            rx, ry = px - report.x_true, py - report.y_true
            px, py = report.x + cs * rx - sn * ry, report.y + sn * rx + cs * ry
            vx, vy = cs * vx - sn * vy, sn * vx + cs * vy
            oyaw = oyaw + report.dyaw
        n = len(det_idx)
        noise = self.rng.standard_normal((n, 7))
        objs = np.empty((n, 8))
        objs[:, 0] = px + c.pos_std * noise[:, 0]
        objs[:, 1] = py + c.pos_std * noise[:, 1]
        objs[:, 2] = vx + c.vel_std * noise[:, 2]
        objs[:, 3] = vy + c.vel_std * noise[:, 3]
        objs[:, 4] = wrap_angle(oyaw + c.yaw_std * noise[:, 4])
        objs[:, 5] = np.maximum(scene.length[det_idx] + c.size_std * noise[:, 5], 0.1)
        objs[:, 6] = np.maximum(scene.width[det_idx] + c.size_std * noise[:, 6], 0.1)
        objs[:, 7] = np.clip(0.6 + 0.4 * vis, 0.0, 1.0)
        return objs

    def _false_positives(self, sx: float, sy: float, heading: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Poisson-many ghost objects uniform in the sensor's sector, with their ids; None when
        there are none this step."""
        c = self.config
        nfp = int(self.rng.poisson(c.fp_rate)) if c.fp_rate > 0 else 0
        if not nfp:
            return None
        rng = self.rng
        r = c.range_m * np.sqrt(rng.random(nfp))
        b = heading + (rng.random(nfp) - 0.5) * np.radians(c.fov_deg)
        fp = np.empty((nfp, 8))
        fp[:, 0] = sx + r * np.cos(b)
        fp[:, 1] = sy + r * np.sin(b)
        fp[:, 2:4] = rng.normal(0.0, 1.0, (nfp, 2))
        fp[:, 4] = rng.uniform(-np.pi, np.pi, nfp)
        fp[:, 5] = 4.5
        fp[:, 6] = 1.8
        fp[:, 7] = rng.uniform(c.fp_conf[0], c.fp_conf[1], nfp)
        fp_ids = FP_ID_BASE + (self._fp_counter + np.arange(nfp)) % FP_ID_SPAN
        self._fp_counter += nfp
        return fp, fp_ids.astype(np.int64)
