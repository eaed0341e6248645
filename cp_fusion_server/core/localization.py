"""Step 1: one particle filter per agent, on the paper's kinematic model (§III-B step 1).

State per particle: (x, y, θ) of the vehicle's reference point (centre of the axis) in the map
frame. Motion model (``motion_model="paper"``, the paper's; ``"centre"``, the default, takes the reference
point at the vehicle centre: no lateral term, the reported yaw rate as is): ẋ = v cosθ − (v tanφ / 2) sinθ, ẏ = v sinθ + (v tanφ / 2) cosθ,
θ̇ = (v / l) tanφ, with φ the steering angle and l the wheelbase. (The paper prints
``− … cosθ`` in ẏ; the lateral velocity of a point half a wheelbase ahead of the rear axle is
+(v tanφ / 2) along the left normal (−sinθ, cosθ), so the sign here is +.)

The agents report speed and yaw rate, not φ: tanφ = l·ω / v, clipped to the steering limit.
The clip is also the v ≈ 0 guard: a car cannot turn on the spot, so with v → 0 the effective
yaw rate v·tanφ / l → 0 and no division by zero happens. Integration over dt uses the midpoint
heading (exact for straight motion; second order in ω·dt otherwise).

Additive Gaussian process noise (scaled by √dt) keeps the particle cloud from degenerating;
the measurement is the agent's self-reported x, y, θ with Gaussian noise (angle difference
wrapped). Only the agent's own reports enter, as in the paper. Headings: ``yaw_proposal=
"prior"`` (the bootstrap filter, the paper's) adds the heading noise in the prediction;
``"optimal"`` draws each particle's heading from its Gaussian posterior given the reported
heading and weighs the report against the predicted heading with both variances, which keeps
the filter averaging positions when headings are reported far sharper than the process noise.

Everything is vectorised over particles *and* over the agents updated in one call: the bank
keeps all particles in one ``(capacity, N, 3)`` pool. Systematic resampling is vectorised with
one ``np.searchsorted`` over row-offset cumulative sums whose last value is forced to 1, which
is both faster than filterpy's Python loop and cannot index past the end.

Timing rules per agent: the first message (or the first after a gap longer than ``max_gap_s``,
or after the filter has lost track of the reports) re-initialises the particles around the
measurement; dt < 0 (out of order) is ignored and the estimate returned unchanged; dt == 0
(duplicate stamp) re-weights without predicting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = ["PFParams", "PoseEstimate", "ParticleFilterBank", "systematic_resample_rows", "wrap_angle"]


_TWO_PI = 2 * np.pi


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angle(s) wrapped to [-π, π): ``(a + π) % 2π − π``, bit for bit.

    numpy's float ``%`` is a per-element ``fmod`` plus a sign fix (no SIMD). For t = a + π in
    [−2π, 4π) — every angle the filters produce — the same result takes a few vector passes:
    t is its own remainder on [0, 2π), t − 2π is exact on [2π, 4π) (Sterbenz), and on [−2π, 0)
    numpy itself returns the rounded t + 2π; an array reaching outside (or with a NaN) goes
    through ``%``."""
    t = np.asarray(a) + np.pi
    if t.ndim == 0 or t.dtype != np.float64 or not (t.min() >= -_TWO_PI and t.max() < 2 * _TWO_PI):  # NaN: False
        return t % _TWO_PI - np.pi
    r = t.copy()
    np.add(t, _TWO_PI, out=r, where=t < 0.0)
    np.subtract(t, _TWO_PI, out=r, where=t >= _TWO_PI)
    r -= np.pi
    return r


def systematic_resample_rows(weights: np.ndarray, rng: np.random.Generator | np.ndarray) -> np.ndarray:
    """Systematic resampling of every row of ``weights`` (K, N) at once.

    Returns indices (K, N) into each row. Row k's cumulative sum is shifted by k so that a single
    searchsorted serves all rows; its last value is forced to exactly k+1, so the search can never
    run past the end even when rounding leaves the sum just below 1. ``rng``: a generator, or
    the K uniform offsets in [0, 1) themselves (one per row, e.g. from per-agent generators).
    """
    w = np.asarray(weights, dtype=np.float64)
    k, n = w.shape
    cum = np.cumsum(w / w.sum(axis=1, keepdims=True), axis=1)
    cum[:, -1] = 1.0
    offs = np.arange(k, dtype=np.float64)[:, None]
    u = rng.random((k, 1)) if isinstance(rng, np.random.Generator) else np.asarray(rng, dtype=np.float64).reshape(k, 1)
    positions = (u + np.arange(n)[None, :]) / n
    flat = np.searchsorted((cum + offs).ravel(), (positions + offs).ravel(), side="right")
    idx = flat.reshape(k, n) - (np.arange(k) * n)[:, None]
    clipped: np.ndarray = np.clip(idx, 0, n - 1)
    return clipped


class PFParams(BaseModel):
    """Step 1's particle filters (one per agent, all with these settings); the defaults are the
    shipped configuration (``fusion.particles`` of ``cp-fusion``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    count: int = Field(1024, ge=8, le=65536, description="particles per agent's filter")
    motion_model: Literal["paper", "centre"] = Field(
        "centre",
        description="kinematics: paper (reference point on the axis, lateral term) or centre (vehicle "
        "centre moving along its heading, as SUMO and GNSS/INS report)",
    )
    process_std_xy: float = Field(
        0.15, ge=0.0, le=10.0, description="position process noise, m per sqrt(s) (what the motion model misses)"
    )
    process_std_yaw: float = Field(0.05, ge=0.0, description="heading process noise, rad per sqrt(s)")
    yaw_proposal: Literal["prior", "optimal"] = Field(
        "optimal",
        description="headings: prior (the motion's noise alone, the bootstrap filter) or optimal (drawn "
        "given the reported heading, so a sharply reported heading leaves enough particles with weight)",
    )
    max_gap_s: float = Field(2.0, gt=0.0, description="a longer silence re-initialises the agent's filter")
    wheelbase: float = Field(2.7, gt=0.0, description="l, metres (paper kinematics)")
    max_steer: float = Field(math.radians(40.0), gt=0.0, lt=math.pi / 2, description="steering limit, rad")
    lost_sigma: float = Field(8.0, gt=0.0, description="re-init when the report is this many sigma from every particle")
    min_std_xy: float = Field(0.02, gt=0.0, description="floor on the reported position sigma, m")
    min_std_yaw: float = Field(0.002, gt=0.0, description="floor on the reported heading sigma, rad")


@dataclass(frozen=True)
class PoseEstimate:
    """Filter output for one agent: weighted mean pose and 3×3 covariance (x, y, θ)."""

    x: float
    y: float
    yaw: float
    cov: np.ndarray
    reinitialised: bool = False
    ignored: bool = False
    sigma: float | None = None  # cached pos_sigma (computed for all agents at once)

    @property
    def pose(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw])

    @property
    def pos_sigma(self) -> float:
        """√(largest eigenvalue) of the position covariance: the 1σ semi-major axis, metres."""
        if self.sigma is not None:
            return self.sigma
        return float(math.sqrt(max(np.linalg.eigvalsh(self.cov[:2, :2]).max(), 0.0)))


class ParticleFilterBank:
    """All agents' particle filters, in one pool so updates vectorise over agents.

    Each agent draws its noise from its own generator, seeded by (seed, station id): an
    agent's estimate depends on its own reports and the seed only, not on which other agents
    the bank holds or in which order. Region sharding needs that: two servers that see one
    agent among different neighbours estimate it identically.
    """

    def __init__(self, params: PFParams | None = None, rng: np.random.Generator | int | None = 0) -> None:
        self.params = params or PFParams()
        # one base seed for the per-agent generators (drawn once from a generator, if given one)
        self._base_seed = int(rng.integers(2**63)) if isinstance(rng, np.random.Generator) else int(rng or 0)
        self._rngs: dict[int, np.random.Generator] = {}
        n = self.params.count
        self._cap = 8
        self._particles = np.zeros((self._cap, n, 3))
        self._logw = np.zeros((self._cap, n))
        self._slot: dict[int, int] = {}
        self._free: list[int] = list(range(self._cap))
        self._t_ns: dict[int, int] = {}
        self.stats = {"reinit": 0, "ignored_out_of_order": 0, "updates": 0}

    # -- bookkeeping -------------------------------------------------------------------------
    def __contains__(self, agent_id: int) -> bool:
        return agent_id in self._slot

    @property
    def agents(self) -> list[int]:
        return list(self._slot)

    def forget(self, agent_id: int) -> None:
        """Drop an agent (it left); its slot is reused."""
        slot = self._slot.pop(agent_id, None)
        if slot is not None:
            self._free.append(slot)
            self._t_ns.pop(agent_id, None)
        self._rngs.pop(agent_id, None)

    def _rng(self, agent_id: int) -> np.random.Generator:
        g = self._rngs.get(agent_id)
        if g is None:
            g = self._rngs[agent_id] = np.random.default_rng([self._base_seed, int(agent_id) & (2**63 - 1)])
        return g

    def _normal(self, agent_ids: list[int], rows: np.ndarray) -> np.ndarray:
        """(len(rows), N, 3) standard normal noise, row r from agent agent_ids[r]'s generator."""
        out = np.empty((len(rows), self.params.count, 3))
        for k, r in enumerate(rows):  # drawn into place: the same draws as a stack of arrays, one copy fewer
            self._rng(agent_ids[int(r)]).standard_normal(out=out[k])
        return out

    def particles(self, agent_id: int) -> np.ndarray:
        """Copy of the agent's particles (N, 3)."""
        own: np.ndarray = self._particles[self._slot[agent_id]].copy()
        return own

    def _slot_for(self, agent_id: int) -> int:
        if agent_id in self._slot:
            return self._slot[agent_id]
        if not self._free:
            old = self._cap
            self._cap *= 2
            n = self.params.count
            self._particles = np.concatenate([self._particles, np.zeros((old, n, 3))])
            self._logw = np.concatenate([self._logw, np.zeros((old, n))])
            self._free.extend(range(old, self._cap))
        slot = self._free.pop(0)
        self._slot[agent_id] = slot
        return slot

    # -- update --------------------------------------------------------------------------------
    def update(
        self,
        agent_id: int,
        t_ns: int,
        x: float,
        y: float,
        yaw: float,
        speed: float,
        yaw_rate: float,
        meas_std: tuple[float, float] | float,
    ) -> PoseEstimate:
        """Feed one self-report; ``meas_std`` = (σ_xy m, σ_yaw rad) or a single σ_xy."""
        if isinstance(meas_std, tuple):
            std_xy, std_yaw = float(meas_std[0]), float(meas_std[1])
        else:
            std_xy, std_yaw = float(meas_std), 0.05
        return self.update_many([agent_id], [t_ns], np.array([[x, y, yaw]]), [speed], [yaw_rate], [std_xy], [std_yaw])[
            0
        ]

    def update_many(
        self,
        agent_ids: list[int],
        t_ns: list[int],
        meas: np.ndarray,
        speed: list[float] | np.ndarray,
        yaw_rate: list[float] | np.ndarray,
        std_xy: list[float] | np.ndarray,
        std_yaw: list[float] | np.ndarray,
    ) -> list[PoseEstimate]:
        """Update several agents at once (one vectorised predict / weight / resample)."""
        p = self.params
        k = len(agent_ids)
        if k == 0:
            return []
        if len(set(agent_ids)) != k:
            raise ValueError("agent ids must be unique within one update_many call")
        meas = np.asarray(meas, dtype=np.float64).reshape(k, 3)
        speed = np.asarray(speed, dtype=np.float64)
        yaw_rate = np.asarray(yaw_rate, dtype=np.float64)
        sxy = np.maximum(np.asarray(std_xy, dtype=np.float64), p.min_std_xy)
        syaw = np.maximum(np.asarray(std_yaw, dtype=np.float64), p.min_std_yaw)
        slots = np.array([self._slot_for(a) for a in agent_ids])
        dt, init, ignore = self._timing(agent_ids, t_ns)
        # contiguous slots (the usual case: a stable set of agents) are views, not copies
        contiguous = bool(np.all(np.diff(slots) == 1))
        sel = slice(int(slots[0]), int(slots[0]) + k) if contiguous else slots
        parts = self._particles[sel]  # (k, N, 3)
        logw = self._logw[sel]
        # predict (agents with dt > 0)
        move = (~init) & (~ignore) & (dt > 0)
        yaw_noise = self._predict(parts, logw, move, dt, speed, yaw_rate, agent_ids) if move.any() else None
        # optimal: a moved row's headings are still the motion's prediction; the report is
        # weighed against it with the process and the report's variance together
        q2 = np.where(move, p.process_std_yaw**2 * dt, 0.0) if yaw_noise is not None else np.zeros(k)
        # lost track: report far from every particle -> re-init
        z2 = _mahalanobis2(parts, meas, sxy, np.sqrt(syaw**2 + q2))
        lost = (~init) & (~ignore) & (z2.min(axis=1) > p.lost_sigma**2)
        init |= lost
        if init.any():
            q2 = np.where(init, 0.0, q2)
            self._reinit(parts, logw, np.flatnonzero(init), meas, sxy, syaw, agent_ids)
            z2 = _mahalanobis2(parts, meas, sxy, np.sqrt(syaw**2 + q2))
        if yaw_noise is not None:
            _draw_headings(parts, move & ~init, yaw_noise, meas[:, 2], syaw**2, q2)
        upd = ~ignore
        w = self._weight_and_resample(parts, logw, z2, upd, agent_ids)
        mean_xy, mean_yaw, cov, sig = _weighted_estimate(parts, w)
        # write back
        if not contiguous:
            self._particles[slots] = parts
        self._logw[sel] = np.log(np.maximum(w, 1e-300))
        out = []
        for i, a in enumerate(agent_ids):
            if not ignore[i]:
                self._t_ns[a] = int(t_ns[i])
            out.append(
                PoseEstimate(
                    float(mean_xy[i, 0]),
                    float(mean_xy[i, 1]),
                    float(mean_yaw[i]),
                    cov[i],
                    reinitialised=bool(init[i]),
                    ignored=bool(ignore[i]),
                    sigma=float(sig[i]),
                )
            )
        self.stats["reinit"] += int(init.sum())
        self.stats["ignored_out_of_order"] += int(ignore.sum())
        self.stats["updates"] += int(upd.sum())
        return out

    def _timing(self, agent_ids: list[int], t_ns: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per agent: dt since its last update (s), whether to (re)initialise (first report, or
        a gap over ``max_gap_s``) and whether to ignore the report (older than the last)."""
        k = len(agent_ids)
        dt = np.zeros(k)
        init = np.zeros(k, dtype=bool)
        ignore = np.zeros(k, dtype=bool)
        for i, a in enumerate(agent_ids):
            prev = self._t_ns.get(a)
            if prev is None:
                init[i] = True
            else:
                dt[i] = (int(t_ns[i]) - prev) * 1e-9
                if dt[i] < 0:
                    ignore[i] = True
                elif dt[i] > self.params.max_gap_s:
                    init[i] = True
        return dt, init, ignore

    def _reinit(
        self,
        parts: np.ndarray,
        logw: np.ndarray,
        ii: np.ndarray,
        meas: np.ndarray,
        sxy: np.ndarray,
        syaw: np.ndarray,
        agent_ids: list[int],
    ) -> None:
        """Rows ``ii``: particles drawn afresh around the report, uniform weights (in place)."""
        noise = self._normal(agent_ids, ii)
        noise[:, :, :2] *= sxy[ii, None, None]
        noise[:, :, 2] *= syaw[ii, None]
        parts[ii] = meas[ii, None, :] + noise
        parts[ii, :, 2] = wrap_angle(parts[ii, :, 2])
        logw[ii] = -math.log(self.params.count)

    def _weight_and_resample(
        self, parts: np.ndarray, logw: np.ndarray, z2: np.ndarray, upd: np.ndarray, agent_ids: list[int]
    ) -> np.ndarray:
        """Normalised weights after the measurement update of rows ``upd``; rows whose effective
        sample size fell below N/2 are resampled (systematic, in place) to uniform weights."""
        n = self.params.count
        logw = np.where(upd[:, None], logw - 0.5 * z2, logw)
        logw -= logw.max(axis=1, keepdims=True)
        w: np.ndarray = np.exp(logw)
        w /= w.sum(axis=1, keepdims=True)
        neff = 1.0 / np.sum(w**2, axis=1)
        rs = upd & (neff < n / 2)
        if rs.any():
            ri = np.flatnonzero(rs)
            idx = systematic_resample_rows(w[ri], np.array([self._rng(agent_ids[int(r)]).random() for r in ri]))
            parts[ri] = np.take_along_axis(parts[ri], idx[:, :, None], axis=1)
            w[ri] = 1.0 / n
        return w

    def _turn(self, v: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(effective yaw rate, lateral speed of the reference point) of each row.

        ``paper``: the kinematic model with its lateral term v·tanφ/2 and the steering limit.
        ``centre``: the reference point is the vehicle centre, which moves along its heading
        (what SUMO and most localization outputs report): no lateral term, the reported yaw
        rate as is."""
        p = self.params
        if p.motion_model == "centre":
            return w, np.zeros_like(v)
        tmax = math.tan(p.max_steer)
        with np.errstate(divide="ignore", invalid="ignore"):
            tan_phi = np.where(np.abs(v) > 1e-3, np.clip(p.wheelbase * w / v, -tmax, tmax), 0.0)
        return v * tan_phi / p.wheelbase, v * tan_phi / 2.0

    def _predict(
        self,
        parts: np.ndarray,
        logw: np.ndarray,
        move: np.ndarray,
        dt: np.ndarray,
        speed: np.ndarray,
        yaw_rate: np.ndarray,
        agent_ids: list[int],
    ) -> np.ndarray | None:
        """Kinematic prediction (in place) of the rows in ``move``. With the optimal yaw proposal
        the headings get no noise here: the returned (k, N) standard normals are drawn from
        the posterior given the report instead (``_draw_headings``); else None."""
        p = self.params
        mi = slice(None) if move.all() else np.flatnonzero(move)
        v = speed[mi]
        omega, lat = self._turn(v, yaw_rate[mi])
        h = dt[mi]
        th = parts[mi, :, 2]
        thm = th + 0.5 * (omega * h)[:, None]
        c, s = np.cos(thm), np.sin(thm)
        noise = self._normal(agent_ids, np.flatnonzero(move))
        sq = np.sqrt(h)[:, None]
        parts[mi, :, 0] += (v * h)[:, None] * c - (lat * h)[:, None] * s + noise[:, :, 0] * p.process_std_xy * sq
        parts[mi, :, 1] += (v * h)[:, None] * s + (lat * h)[:, None] * c + noise[:, :, 1] * p.process_std_xy * sq
        if p.yaw_proposal == "optimal":
            parts[mi, :, 2] = wrap_angle(th + (omega * h)[:, None])
            full = np.zeros(parts.shape[:2])
            full[mi] = noise[:, :, 2]
            return full
        parts[mi, :, 2] = wrap_angle(th + (omega * h)[:, None] + noise[:, :, 2] * p.process_std_yaw * sq)
        return None


def _draw_headings(
    parts: np.ndarray, rows: np.ndarray, noise: np.ndarray, z_yaw: np.ndarray, r2: np.ndarray, q2: np.ndarray
) -> None:
    """The optimal proposal for the heading (in place, rows ``rows``): given the predicted
    heading θ̂ (process variance q²) and the report z (variance r²), θ ~ N(θ̂ + q²/(q²+r²)·(z − θ̂),
    q²r²/(q²+r²)). A report far sharper than the process noise (a 0.001 rad heading against
    0.016 rad of noise per step) would otherwise leave a handful of particles with weight, so
    the position would be resampled at random every step instead of averaging the reports."""
    ri = np.flatnonzero(rows)
    if not len(ri):
        return
    q, r = q2[ri, None], r2[ri, None]
    gain = q / (q + r)
    th = parts[ri, :, 2]
    mu = th + gain * wrap_angle(z_yaw[ri, None] - th)
    parts[ri, :, 2] = wrap_angle(mu + noise[ri] * np.sqrt(q * r / (q + r)))


def _mahalanobis2(parts: np.ndarray, meas: np.ndarray, sxy: np.ndarray, syaw: np.ndarray) -> np.ndarray:
    """``(k, N)`` squared normalised distance of every particle to its agent's report."""
    d = parts - meas[:, None, :]
    d[:, :, 2] = wrap_angle(d[:, :, 2])
    z2: np.ndarray = (d[:, :, 0] ** 2 + d[:, :, 1] ** 2) / (sxy**2)[:, None] + d[:, :, 2] ** 2 / (syaw**2)[:, None]
    return z2


def _weighted_estimate(parts: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted mean position and circular-mean yaw, the K×3×3 covariance, and the 1-σ of
    the position's major axis, of every row."""
    mean_xy = np.einsum("kn,knd->kd", w, parts[:, :, :2])
    mean_yaw = np.arctan2(np.sum(w * np.sin(parts[:, :, 2]), axis=1), np.sum(w * np.cos(parts[:, :, 2]), axis=1))
    dev = np.concatenate(
        [parts[:, :, :2] - mean_xy[:, None, :], wrap_angle(parts[:, :, 2:] - mean_yaw[:, None, None])], axis=2
    )
    cov = np.matmul((dev * w[:, :, None]).transpose(0, 2, 1), dev)  # K×3×3 weighted covariance
    sig = np.sqrt(np.maximum(np.linalg.eigvalsh(cov[:, :2, :2])[:, -1], 0.0))
    return mean_xy, mean_yaw, cov, sig
