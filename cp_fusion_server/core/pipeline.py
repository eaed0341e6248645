"""The fusion core: one call per fusion period, arrays in, arrays out.

``FusionCore(config).step(t_ns, agents) -> FusionOutput`` runs the paper's steps in order:

0. (optional, ``cooperative_localization``) each report fused with the others' detections of it;
1. localize: each agent's self-report updates its particle filter (all agents vectorised),
   on the ``motion_model`` (``paper`` or ``centre``);
2. fov: each agent's labels at its estimated pose, its objects moved rigidly with the pose
   correction (the paper: "measurements and observations are placed accordingly");
   (optional, ``object_consensus``) several agents' boxes of one vehicle moved to one centre;
   (optional, ``registration``) each view translated to agree with the others';
3. fuse: label counts, then log-odds fusion under the ``evidence`` model (``binary``, the
   paper's; ``soft``; ``calibrated``) with per-agent sensor models;
4. track: the prior (reset or predict) and remembering the posterior;
5. reliability: checks (a)–(d) on the views that are fused, trust weights (if on),
   uncertain-cell map of the final posterior.

Every option is a field of ``FusionConfig``; no caller edits the output afterwards. The live
server and the offline evaluation both call exactly this: same config (seed) and inputs, same output.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from cp_schemas.geometry.grid import GridSpec

from .bayes import (
    LabelCounts,
    SensorModel,
    accumulate,
    count_labels,
    fuse_logodds,
    fused_from_counts,
    logodds_from_counts,
    logodds_to_prob,
    uncertain_mask,
    window_outputs,
)
from .coloc import cooperative_fix
from .config import FusionConfig, FusionParams
from .consensus import consensus_positions
from .evidence import (
    BinaryEvidence,
    CalibratedEvidence,
    SoftEvidence,
    calibrated_rows,
    soft_bins,
    soft_evidence,
)
from .extensions import compensate_objects, compensate_pose, rigid_move, trust_weight
from .fov import AgentView, ViewRequest, compute_views
from .inputs import OBJECT_COLUMNS, AgentInput
from .localization import ParticleFilterBank
from .registration import register_views
from .reliability import ReliabilityReport, assess
from .screening import Screener
from .tracking import Tracker, velocity_cells

__all__ = ["FusionConfig", "FusionParams", "AgentInput", "FusionOutput", "FusionCore", "OBJECT_COLUMNS"]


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
    shifts: dict[int, tuple[int, int]] = field(default_factory=dict)  # registration: station -> (rows, cols)
    evidence_sigma_cells: list[float] = field(default_factory=list)  # σ each view's graded evidence used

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


class _Laps:
    """Accumulated wall time per stage name (a stage may run in several pieces)."""

    def __init__(self) -> None:
        self.t0 = self.last = time.perf_counter()
        self.timing: dict[str, float] = {"localize": 0.0, "fov": 0.0, "fuse": 0.0, "track": 0.0, "reliability": 0.0}

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.timing[name] = self.timing.get(name, 0.0) + now - self.last
        self.last = now

    def done(self) -> dict[str, float]:
        self.timing["total"] = time.perf_counter() - self.t0
        return self.timing


def freshest(agents: list[AgentInput]) -> list[AgentInput]:
    """One report per agent (the freshest), in a fixed order: station id."""
    latest: dict[int, AgentInput] = {}
    for a in agents:
        if a.station_id not in latest or a.t_ns >= latest[a.station_id].t_ns:
            latest[a.station_id] = a
    return [latest[k] for k in sorted(latest)]


@dataclass
class _Fused:
    logodds: np.ndarray | Callable[[], np.ndarray]
    probability: np.ndarray
    uncertain: np.ndarray | None  # None: computed from the log-odds afterwards
    base_rate: np.ndarray | None  # the calibrated occupancy prior added this step (not remembered)


class FusionCore:
    """Stateful fusion core (particle filters and tracker persist between steps)."""

    def __init__(
        self,
        config: FusionConfig,
        static_occluders: np.ndarray | None = None,
        views_fn: Callable[..., list[AgentView]] | None = None,
    ) -> None:
        """``views_fn``: a drop-in for ``compute_views`` (same views), e.g. ``ViewWorkers``."""
        if config.trust_weighting and config.screening is not None:
            raise ValueError(
                "trust weighting and misbehaviour screening are two trust designs: choose one "
                "(trust weighting needs screening=None)"
            )
        self.config = config
        self.spec = config.grid
        if static_occluders is not None:
            static_occluders = np.asarray(static_occluders, dtype=bool)
            if static_occluders.shape != self.spec.shape:
                raise ValueError("static occluder grid must match the grid shape")
        self.static = static_occluders
        self._views_fn = views_fn or compute_views
        self._fresh_state()

    def _fresh_state(self) -> None:
        """The particle filters (seeded from the config) and the tracked grid of a new core."""
        config = self.config
        rng = np.random.default_rng(config.seed)
        self.bank = ParticleFilterBank(
            config.particles,
            rng,
        )
        self.tracker = Tracker(self.spec, config.tracking_mode, config.tracking_tau_s, config.tracking_clamp)
        ev = config.evidence
        self._calibrated = calibrated_rows(ev) if isinstance(ev, CalibratedEvidence) else None
        self.screener = Screener(config.screening, self.spec) if config.screening is not None else None

    def forget(self, station_id: int) -> None:
        """Drop an agent's filter and suspicion (the server calls this when an agent leaves for good)."""
        self.bank.forget(station_id)
        if self.screener is not None:
            self.screener.forget(station_id)

    def reset(self) -> None:
        """Forget every agent and the tracked grid (same state as a new core, same seed)."""
        self._fresh_state()

    def model_for(self, station_id: int) -> SensorModel:
        return self.config.sensor_models.get(station_id, self.config.sensor_model)

    # -- the step, stage by stage -------------------------------------------------------------
    def step(self, t_ns: int, agents: list[AgentInput]) -> FusionOutput:
        """Fuse the agents' latest reports into the grid at fusion time ``t_ns``."""
        cfg, spec = self.config, self.spec
        laps = _Laps()
        agents = freshest(agents)
        reported_std = [float(a.pos_std) for a in agents]  # before cooperative localization
        if cfg.cooperative_localization is not None:
            agents = cooperative_fix(agents, cfg.cooperative_localization)
        poses, covs, sigmas = self.localize(agents)
        laps.lap("localize")
        views, allobj = self.place_views(t_ns, agents, poses, sigmas)
        models = [self.model_for(a.station_id) for a in agents]
        shifts: dict[int, tuple[int, int]] = {}
        if cfg.registration is not None:
            search = [max(s, a.pos_std) for s, a in zip(sigmas, agents)]
            views, sh = register_views(spec, views, models, search, cfg.registration)
            shifts = {a.station_id: d for a, d in zip(agents, sh)}
        laps.lap("fov")
        counts = count_labels(spec, views)
        laps.lap("fuse")
        reports = assess(spec, views, sigmas, counts, cfg.cov_threshold)
        trust = self.trust(reports)
        keep = None if self.screener is None else self.screener.apply(t_ns, agents, views, counts, reports)
        fv, fm, fsig, fstd = views, models, sigmas, reported_std
        if keep is not None:  # screening removed the detected liars' evidence
            fv, fm = [views[i] for i in keep], [models[i] for i in keep]
            fsig, fstd = [sigmas[i] for i in keep], [reported_std[i] for i in keep]
            counts = count_labels(spec, fv)
        joint = self.joint_fov(counts)
        laps.lap("reliability")
        prior = self.tracker.prior(t_ns, self._velocity(t_ns, allobj))
        laps.lap("track")
        ev_sigma = self.evidence_sigma_cells(fsig)
        fused = self.fuse(fv, fm, trust if keep is None else [1.0] * len(fv), ev_sigma, fstd, counts, joint, prior)
        laps.lap("fuse")
        lo = self.remember(t_ns, fused)
        laps.lap("track")
        unc = fused.uncertain if fused.uncertain is not None else uncertain_mask(self._lo(fused), cfg.uncertainty_band)
        n_joint = int(np.count_nonzero(joint))
        sl = counts.window
        frac_in = float(np.count_nonzero(unc[sl] & joint[sl]) / n_joint) if n_joint else 1.0
        laps.lap("reliability")
        return FusionOutput(
            t_ns=t_ns,
            spec=spec,
            probability=fused.probability,
            _logodds=lo,
            uncertain=unc,
            uncertain_fraction=int(np.count_nonzero(unc)) / unc.size,
            uncertain_fraction_in_fov=frac_in,
            joint_fov=joint,
            station_ids=[a.station_id for a in agents],
            poses=poses,
            covariances=covs,
            views=views,
            reports=reports,
            timing=laps.done(),
            shifts=shifts,
            evidence_sigma_cells=ev_sigma,
        )

    def localize(self, agents: list[AgentInput]) -> tuple[np.ndarray, np.ndarray, list[float]]:
        """Step 1: (K×3 estimated poses, K×3×3 covariances, K position 1σ in m)."""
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
        return poses, covs, [e.pos_sigma for e in ests]

    def place_views(
        self,
        t_ns: int,
        agents: list[AgentInput],
        poses: np.ndarray,
        sigmas: list[float],
    ) -> tuple[list[AgentView], np.ndarray]:
        """Step 2: every agent's labels at its estimated pose (poses compensated in place when latency
        compensation is on; boxes, poses and ``sigmas`` moved by ``object_consensus``); returns the
        views and all objects as placed."""
        cfg = self.config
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
            allobj = rigid_move(allobj, reported[owner], poses[owner])
        if cfg.latency_compensation:
            # never extrapolated beyond the filter's own gap limit: a stale stamp must not fling
            # an agent kilometres (or 2^31 cells) away
            age = np.clip(
                (t_ns - np.array([a.t_ns for a in agents], dtype=np.int64)) * 1e-9, 0.0, cfg.particles.max_gap_s
            )
            if len(allobj):
                allobj = compensate_objects(allobj, age[owner])
            for i, a in enumerate(agents):
                poses[i] = compensate_pose(poses[i], a.vx, a.vy, a.yaw_rate, float(age[i]))
        if cfg.object_consensus is not None and len(allobj):
            allobj, poses[:, :2], sig = consensus_positions(allobj, owner, poses[:, :2], sigmas, cfg.object_consensus)
            sigmas[:] = sig.tolist()  # an agent moved to its group's centre is as sure as the group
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
        views = self._views_fn(self.spec, requests, cfg.dilation_margin, self.static, cfg.bin_scale)
        return views, allobj

    def joint_fov(self, counts: LabelCounts) -> np.ndarray:
        """Cells labelled (free or occupied) by at least one agent."""
        joint = np.zeros(self.spec.shape, dtype=bool)
        if counts.n_occ.size:
            if counts.fast:
                t_joint = np.ones((256, 256), dtype=bool)
                t_joint[0, 0] = False
                joint[counts.window] = counts.lookup(t_joint)
            else:
                joint[counts.window] = (counts.n_occ | counts.n_free) > 0
        return joint

    def trust(self, reports: list[ReliabilityReport]) -> list[float]:
        """Each agent's trust weight (1 unless trust weighting is on); written into its report."""
        cfg = self.config
        if not cfg.trust_weighting:
            return [1.0] * len(reports)
        for r in reports:
            r.trust_weight = trust_weight(r, cfg.trust_scale_m2 / self.spec.resolution**2)
        return [r.trust_weight for r in reports]

    def evidence_sigma_cells(self, sigmas_m: list[float]) -> list[float]:
        """The σ (cells) each agent's graded evidence uses: its filter's 1σ; with registration,
        at most ½ cell (registration works in whole cells: ±½ cell remains)."""
        res = self.spec.resolution
        if self.config.registration is not None:
            return [min(s / res, 0.5) for s in sigmas_m]
        return [s / res for s in sigmas_m]

    def _velocity(self, t_ns: int, allobj: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        if self.config.tracking_mode != "predict":
            return None
        return velocity_cells(self.spec, allobj, self.tracker.dt_s(t_ns), self.config.dilation_margin)

    def fuse(
        self,
        views: list[AgentView],
        models: list[SensorModel],
        trust: list[float],
        sigma_cells: list[float],
        reported_std: list[float],
        counts: LabelCounts,
        joint: np.ndarray,
        prior: np.ndarray | None,
    ) -> _Fused:
        """Step 3 under the configured evidence model (prior: the tracker's, or None)."""
        cfg = self.config
        ev = cfg.evidence
        models = [m.softened(w) if w < 1.0 else m for m, w in zip(models, trust)]
        if isinstance(ev, BinaryEvidence):
            if prior is None and models and counts.fast and all(m == models[0] for m in models):
                # one shared model, no prior: table look-ups on the counts, bit-identical
                prob, unc = fused_from_counts(self.spec, counts, models[0], cfg.uncertainty_band)
                return _Fused(partial(logodds_from_counts, self.spec, counts, models[0]), prob, unc, None)
            lo = fuse_logodds(self.spec, views, models, prior, counts)
            return _Fused(lo, logodds_to_prob(lo), None, None)
        lo = np.zeros(self.spec.shape, dtype=np.float64) if prior is None else np.array(prior, dtype=np.float64)
        base_rate = None
        for i, v in enumerate(views):
            if v.labels.size == 0:
                continue
            if isinstance(ev, SoftEvidence):
                m = models[i]
                inc = soft_evidence(v.labels, ev.sigma_scale * sigma_cells[i], m.p_m1_given_a1, m.p_m1_given_a0)
            else:
                inc = self._calibrated_increment(v.labels, sigma_cells[i], reported_std[i], trust[i])
            accumulate(lo[v.window], inc)
        if isinstance(ev, CalibratedEvidence) and ev.occupied_prior and views:
            assert self._calibrated is not None
            rows = [ev.table.row_for(s) for s in reported_std]
            base_rate = np.where(joint, float(np.mean(self._calibrated[1][rows])), 0.0)
            lo += base_rate
        if prior is None and base_rate is None and counts.n_occ.size:
            # every view lies in the counts' window; outside it the log-odds are 0
            prob, unc = window_outputs(lo, counts.window, cfg.uncertainty_band)
            return _Fused(lo, prob, unc, None)
        return _Fused(lo, logodds_to_prob(lo), None, base_rate)

    def _calibrated_increment(
        self, labels: np.ndarray, sigma_cells: float, reported_std: float, trust: float
    ) -> np.ndarray:
        """One view's calibrated increments: its noise row's ratio of each cell's bin, scaled
        by the agent's trust (the first-order effect of softening its likelihoods)."""
        ev = self.config.evidence
        assert isinstance(ev, CalibratedEvidence) and self._calibrated is not None
        table = self._calibrated[0][ev.table.row_for(reported_std)]
        b = soft_bins(labels, sigma_cells, ev.table.q_bins)
        inc = np.where(b >= 0, table[np.maximum(b, 0)], 0.0)
        return inc * trust if trust < 1.0 else inc

    def remember(self, t_ns: int, fused: _Fused) -> np.ndarray | Callable[[], np.ndarray]:
        """Step 4b (predict mode): remember the posterior, without this step's base rate (a
        decision threshold, not evidence: carried over it would add up step after step)."""
        if self.config.tracking_mode != "predict":
            return fused.logodds
        lo = self._lo(fused)
        self.tracker.commit(t_ns, lo if fused.base_rate is None else lo - fused.base_rate)
        return lo

    @staticmethod
    def _lo(fused: _Fused) -> np.ndarray:
        if callable(fused.logodds):
            fused.logodds = fused.logodds()
        return fused.logodds
