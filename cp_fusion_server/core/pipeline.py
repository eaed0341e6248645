"""The fusion core: one call per fusion period, arrays in, arrays out.

``FusionCore(config).step(t_ns, agents) -> FusionOutput`` runs the paper's steps in order:

1. localize: each agent's self-report updates its particle filter (all agents vectorised);
2. fov: each agent's labels at its estimated pose, its objects moved rigidly with the pose
   correction (the paper: "measurements and observations are placed accordingly");
3. fuse: label counts, then log-odds fusion with per-agent sensor models;
4. track: the prior (reset or predict) and remembering the posterior;
5. reliability: checks (a)–(d), trust weights (if on), uncertain-cell map.

The live server and the offline evaluation both call exactly this; with the same config (seed)
and inputs the output is identical.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cp_schemas.geometry.grid import GridSpec

from .bayes import (
    SensorModel,
    count_labels,
    fuse_logodds,
    fused_from_counts,
    logodds_from_counts,
    logodds_to_prob,
    uncertain_mask,
)
from .extensions import compensate_objects, compensate_pose, trust_weight
from .fov import AgentView, Sensor, ViewRequest, compute_views
from .localization import ParticleFilterBank, PFParams, wrap_angle
from .reliability import ReliabilityReport, assess
from .tracking import Tracker, velocity_cells

__all__ = ["FusionConfig", "AgentInput", "FusionOutput", "FusionCore", "OBJECT_COLUMNS"]

#: columns of ``AgentInput.objects``
OBJECT_COLUMNS = ("x", "y", "vx", "vy", "yaw", "length", "width", "existence_conf")


class FusionConfig(BaseModel):
    """Everything that decides the core's output (with the inputs)."""

    model_config = ConfigDict(frozen=True)

    grid: GridSpec
    tracking_mode: Literal["reset", "predict"] = "reset"
    tracking_tau_s: float = Field(1.0, gt=0, description="predict mode: decay time constant toward 0.5")
    tracking_clamp: float = Field(8.0, gt=0, description="predict mode: |log-odds| bound of the carried state")
    sensor_model: SensorModel = SensorModel()
    sensor_models: dict[int, SensorModel] = Field(default_factory=dict, description="per station_id overrides")
    dilation_margin: float = Field(0.0, ge=0, description="metres added round perceived boxes")
    uncertainty_band: float = Field(0.1, ge=0, le=0.5, description="|p − 0.5| < band is uncertain")
    cov_threshold: float = Field(0.5, gt=0, description="max 1σ position semi-axis (m) to be reliable")
    latency_compensation: bool = False
    trust_weighting: bool = False
    trust_scale_m2: float = Field(2.0, gt=0, description="conflict area (m²) that divides trust by e")
    ego_footprint_occupied: bool = Field(True, description="an agent's own footprint is occupied in its labels (check 2.1 needs it)")
    objects_follow_pose_correction: bool = Field(
        True, description="move an agent's objects rigidly with its pose correction (reported -> estimated)"
    )
    min_existence_conf: float = Field(0.0, ge=0, le=1)
    wheelbase: float = Field(2.7, gt=0)
    n_particles: int = Field(256, ge=8)
    pf_proc_std_xy: float = Field(0.3, ge=0)
    pf_proc_std_yaw: float = Field(0.05, ge=0)
    pf_max_gap_s: float = Field(2.0, gt=0)
    bin_scale: float = Field(1.0, gt=0, description="angle bins per cell of arc at full range")
    seed: int = 0


@dataclass
class AgentInput:
    """One agent's latest report, in the map frame (ENU m, rad CCW from +x, ns).

    ``sensors``: list of (fov_rad, range_m, mount_x, mount_y, mount_yaw) or ``Sensor``.
    ``objects``: (n, 8) float array, columns ``OBJECT_COLUMNS`` =
    [x, y, vx, vy, yaw, length, width, existence_conf], map frame, centre of the box.
    """

    station_id: int
    t_ns: int
    x: float
    y: float
    yaw: float
    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0
    pos_std: float = 0.3
    yaw_std: float = 0.02
    length: float = 4.5
    width: float = 1.8
    sensors: Sequence[Sensor | tuple[float, ...]] = field(default_factory=lambda: [(2 * math.pi, 50.0, 0.0, 0.0, 0.0)])
    objects: np.ndarray = field(default_factory=lambda: np.zeros((0, 8)))

    def sensor_list(self) -> list[Sensor]:
        return [s if isinstance(s, Sensor) else Sensor(*map(float, s)) for s in self.sensors]


@dataclass
class FusionOutput:
    """Result of one fusion step."""

    t_ns: int
    spec: GridSpec
    probability: np.ndarray  # float32 H×W
    _logodds: np.ndarray | Callable[[], np.ndarray]  # float64 H×W, or how to compute it
    uncertain: np.ndarray  # bool H×W
    uncertain_fraction: float  # of the whole grid
    uncertain_fraction_in_fov: float  # of the joint FoV
    joint_fov: np.ndarray  # bool H×W: labelled by at least one agent
    station_ids: list[int]
    poses: np.ndarray  # K×3 estimated (x, y, yaw) used for the FoV
    covariances: np.ndarray  # K×3×3 particle covariance
    views: list[AgentView]
    reports: list[ReliabilityReport]
    timing: dict[str, float]  # step -> seconds

    @property
    def logodds(self) -> np.ndarray:
        """Posterior log-odds, float64 H×W (computed on first access in the reset fast path)."""
        if callable(self._logodds):
            self._logodds = self._logodds()
        return self._logodds

    @logodds.setter
    def logodds(self, value: np.ndarray) -> None:
        self._logodds = value

    @property
    def labels(self) -> np.ndarray:
        """Per-agent labels K×H×W uint8 (built on demand: windows are what is stored)."""
        out = np.zeros((len(self.views),) + self.spec.shape, dtype=np.uint8)
        for i, v in enumerate(self.views):
            out[(i,) + v.window] = v.labels
        return out

    def report_for(self, station_id: int) -> ReliabilityReport:
        return self.reports[self.station_ids.index(station_id)]

    def describe(self) -> str:
        lines = [
            f"t={self.t_ns} ns, {len(self.views)} agents, uncertain {self.uncertain_fraction:.3f} of grid, "
            f"{self.uncertain_fraction_in_fov:.3f} of joint FoV"
        ]
        lines += [r.describe() for r in self.reports]
        return "\n".join(lines)


class FusionCore:
    """Stateful fusion core (particle filters and tracker persist between steps)."""

    def __init__(self, config: FusionConfig, static_occluders: np.ndarray | None = None) -> None:
        self.config = config
        self.spec = config.grid
        if static_occluders is not None:
            static_occluders = np.asarray(static_occluders, dtype=bool)
            if static_occluders.shape != self.spec.shape:
                raise ValueError("static occluder grid must match the grid shape")
        self.static = static_occluders
        self._fresh_state()

    def _fresh_state(self) -> None:
        """The particle filters (seeded from the config) and the tracked grid of a new core."""
        config = self.config
        rng = np.random.default_rng(config.seed)
        self.bank = ParticleFilterBank(
            PFParams(
                n_particles=config.n_particles,
                wheelbase=config.wheelbase,
                proc_std_xy=config.pf_proc_std_xy,
                proc_std_yaw=config.pf_proc_std_yaw,
                max_gap_s=config.pf_max_gap_s,
            ),
            rng,
        )
        self.tracker = Tracker(self.spec, config.tracking_mode, config.tracking_tau_s, config.tracking_clamp)

    def forget(self, station_id: int) -> None:
        """Drop an agent's filter (the server calls this when an agent leaves for good)."""
        self.bank.forget(station_id)

    def reset(self) -> None:
        """Forget every agent and the tracked grid (same state as a new core, same seed).

        Only the core's state is rebuilt: re-running ``__init__`` would also reset a subclass's
        own parameters to their defaults."""
        self._fresh_state()

    def model_for(self, station_id: int) -> SensorModel:
        return self.config.sensor_models.get(station_id, self.config.sensor_model)

    def step(self, t_ns: int, agents: list[AgentInput]) -> FusionOutput:
        """Fuse the agents' latest reports into the grid at fusion time ``t_ns``."""
        cfg = self.config
        spec = self.spec
        timing: dict[str, float] = {}
        t0 = time.perf_counter()
        # one report per agent (the freshest), in a fixed order: station id
        latest: dict[int, AgentInput] = {}
        for a in agents:
            if a.station_id not in latest or a.t_ns >= latest[a.station_id].t_ns:
                latest[a.station_id] = a
        agents = [latest[k] for k in sorted(latest)]
        # 1 localize
        ests = self.bank.update_many(
            [a.station_id for a in agents],
            [a.t_ns for a in agents],
            np.array([[a.x, a.y, a.yaw] for a in agents]).reshape(-1, 3),
            [a.vx * math.cos(a.yaw) + a.vy * math.sin(a.yaw) for a in agents],
            [a.yaw_rate for a in agents],
            [a.pos_std for a in agents],
            [a.yaw_std for a in agents],
        )
        poses = np.array([e.pose for e in ests]).reshape(-1, 3)
        covs = np.array([e.cov for e in ests]).reshape(-1, 3, 3)
        sigmas = [e.pos_sigma for e in ests]
        t1 = time.perf_counter()
        timing["localize"] = t1 - t0
        # 2 fov
        # all agents' objects in one array (one vectorised pass for the pose correction and the
        # latency compensation), then split back per agent
        objs = [np.asarray(a.objects, dtype=np.float64).reshape(-1, 8) for a in agents]
        if cfg.min_existence_conf > 0:
            objs = [o[o[:, 7] >= cfg.min_existence_conf] for o in objs]
        n_per = np.array([len(o) for o in objs], dtype=np.int64)
        allobj = np.concatenate(objs) if objs else np.zeros((0, 8))
        owner = np.repeat(np.arange(len(agents)), n_per)
        reported = np.array([[a.x, a.y, a.yaw] for a in agents]).reshape(-1, 3)
        if cfg.objects_follow_pose_correction and len(allobj):
            allobj = _rigid_move(allobj, reported[owner], poses[owner])
        if cfg.latency_compensation:
            # never extrapolated beyond the filter's own gap limit: a stale stamp must not fling
            # an agent kilometres (or 2^31 cells) away
            age = np.clip((t_ns - np.array([a.t_ns for a in agents], dtype=np.int64)) * 1e-9, 0.0, cfg.pf_max_gap_s)
            if len(allobj):
                allobj = compensate_objects(allobj, age[owner])
            for i, a in enumerate(agents):
                poses[i] = compensate_pose(poses[i], a.vx, a.vy, a.yaw_rate, float(age[i]))
        objs_used = np.split(allobj, np.cumsum(n_per)[:-1]) if len(agents) else []
        requests = [
            ViewRequest(
                a.station_id,
                poses[i],
                a.sensor_list(),
                objs_used[i][:, [0, 1, 4, 5, 6]],
                (a.length, a.width) if cfg.ego_footprint_occupied else None,
            )
            for i, a in enumerate(agents)
        ]
        views: list[AgentView] = compute_views(spec, requests, cfg.dilation_margin, self.static, cfg.bin_scale)
        t2 = time.perf_counter()
        timing["fov"] = t2 - t1
        # 3a counts (shared by fusion and check 2.2)
        counts = count_labels(spec, views)
        t3 = time.perf_counter()
        # 5a reliability checks (before fusion: trust weighting needs them)
        reports = assess(spec, views, sigmas, counts, cfg.cov_threshold)
        models = [self.model_for(a.station_id) for a in agents]
        if cfg.trust_weighting:
            for j, r in enumerate(reports):
                r.trust_weight = trust_weight(r, cfg.trust_scale_m2 / spec.resolution**2)
                models[j] = models[j].softened(r.trust_weight)
        t4 = time.perf_counter()
        # 4a prior
        vel = None
        if cfg.tracking_mode == "predict":
            vel = velocity_cells(spec, allobj, self.tracker.dt_s(t_ns), cfg.dilation_margin)
        prior = self.tracker.prior(t_ns, vel)
        t5 = time.perf_counter()
        # 3b fusion (one shared model and no prior: table look-ups on the counts, bit-identical)
        unc = None
        if prior is None and models and counts.fast and all(m == models[0] for m in models):
            prob, unc = fused_from_counts(spec, counts, models[0], cfg.uncertainty_band)
            lo: np.ndarray | Callable[[], np.ndarray] = partial(logodds_from_counts, spec, counts, models[0])
        else:
            lo = fuse_logodds(spec, views, models, prior, counts)
            prob = logodds_to_prob(lo)
        t6 = time.perf_counter()
        # 4b remember (predict mode only: reset mode needs no state)
        if cfg.tracking_mode == "predict":
            if callable(lo):
                lo = lo()
            self.tracker.commit(t_ns, lo)
        t7 = time.perf_counter()
        # 5b uncertain map
        if unc is None:
            assert not callable(lo)  # unc is missing only after full fusion, which made lo an array
            unc = uncertain_mask(lo, cfg.uncertainty_band)
        joint = np.zeros(spec.shape, dtype=bool)
        sl = counts.window
        if counts.n_occ.size:
            t_joint = np.ones((256, 256), dtype=bool)
            t_joint[0, 0] = False
            joint[sl] = counts.lookup(t_joint) if counts.fast else (counts.n_occ | counts.n_free) > 0
        n_joint = int(np.count_nonzero(joint))
        n_unc = int(np.count_nonzero(unc))
        frac_in = float(np.count_nonzero(unc[sl] & joint[sl]) / n_joint) if n_joint else 1.0
        t8 = time.perf_counter()
        timing["fuse"] = (t3 - t2) + (t6 - t5)
        timing["track"] = (t5 - t4) + (t7 - t6)
        timing["reliability"] = (t4 - t3) + (t8 - t7)
        timing["total"] = t8 - t0
        return FusionOutput(
            t_ns=t_ns,
            spec=spec,
            probability=prob,
            _logodds=lo,
            uncertain=unc,
            uncertain_fraction=n_unc / unc.size,
            uncertain_fraction_in_fov=frac_in,
            joint_fov=joint,
            station_ids=[a.station_id for a in agents],
            poses=poses,
            covariances=covs,
            views=views,
            reports=reports,
            timing=timing,
        )


def _rigid_move(obj: np.ndarray, reported: np.ndarray, estimated: np.ndarray) -> np.ndarray:
    """Apply each object's agent pose correction (reported -> estimated), velocities too.

    ``reported`` and ``estimated`` are (n, 3) poses, one row per object (its agent's)."""
    dyaw = wrap_angle(estimated[:, 2] - reported[:, 2])
    c, s = np.cos(dyaw), np.sin(dyaw)
    o = obj.copy()
    dx = obj[:, 0] - reported[:, 0]
    dy = obj[:, 1] - reported[:, 1]
    o[:, 0] = estimated[:, 0] + c * dx - s * dy
    o[:, 1] = estimated[:, 1] + s * dx + c * dy
    o[:, 2] = c * obj[:, 2] - s * obj[:, 3]
    o[:, 3] = s * obj[:, 2] + c * obj[:, 3]
    o[:, 4] = obj[:, 4] + dyaw
    return o
