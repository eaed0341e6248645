"""A localization-uncertainty-aware sensor model (beyond the paper), as a wrapper of the core.

The paper's step 3 treats every label of an agent as equally reliable. But an agent that is
localized with position standard deviation σ places its whole view σ off on average, so its
claim "this cell is occupied" is reliable in the middle of a perceived object and a coin toss
on its outline, and "this cell is free" is doubtful next to the objects it perceives.

Model: agent k's occupied labels O_k (its perceived boxes and own footprint, at its estimated
pose) are blurred with a Gaussian of σ_k, the 1σ position semi-axis of its particle filter
(``FusionOutput.covariances``; the core's own localization reliability indicator), to
q_k = G_σk * O_k: the probability that the cell really lies inside something k perceives,
given k's pose uncertainty. Each visible cell is then a *soft* measurement, and its log-odds
increment is the likelihood ratio of the mixture

    l_k = log( (q·P(M=1|A=1) + (1−q)·P(M=0|A=1)) / (q·P(M=1|A=0) + (1−q)·P(M=0|A=0)) )

which is the paper's l_occ at q = 1, l_free at q = 0 and 0 (no information) at q = ½.
Invisible cells still contribute exactly 0 (the paper's rule), so cells outside every FoV keep
the prior. The rest of the pipeline (localization, FoV ray casting, tracking, reliability) is
the unchanged ``FusionCore``: ``LocAwareCore.step`` calls it and recomputes only the fused
log-odds from its views. Implemented here, not in ``cp_fusion_server/core``, because it is an
evaluation study; moving it into the core is a small follow-up (a ``sensor_model_mode``).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from cp_fusion_server.core import FusionCore, logodds_to_prob, uncertain_mask
from cp_fusion_server.core.fov import INVISIBLE, VISIBLE_OCCUPIED

__all__ = ["LocAwareCore", "soft_evidence", "CalSoftCore", "soft_bins", "calibrated_table", "calibrated_evidence"]


def soft_evidence(labels: np.ndarray, sigma_cells: float, p11: float, p10: float,
                  min_sigma_cells: float = 0.25) -> np.ndarray:
    """Per-cell log-odds increments (float64, labels' shape) of one agent's window."""
    occ = (labels == VISIBLE_OCCUPIED).astype(np.float32)
    if sigma_cells > min_sigma_cells:
        k = int(2 * math.ceil(3 * sigma_cells) + 1)
        q = cv2.GaussianBlur(occ, (k, k), sigmaX=sigma_cells, sigmaY=sigma_cells,
                             borderType=cv2.BORDER_CONSTANT).astype(np.float64)
    else:
        q = occ.astype(np.float64)
    np.clip(q, 0.0, 1.0, out=q)
    num = q * p11 + (1.0 - q) * (1.0 - p11)
    den = q * p10 + (1.0 - q) * (1.0 - p10)
    ev = np.log(num / den)
    ev[labels == INVISIBLE] = 0.0
    return ev


def _set_logodds(out, lo: np.ndarray) -> None:
    """Replace the output's log-odds (a plain field in older cores, a lazy property now)."""
    try:
        out.logodds = lo
    except AttributeError:
        out._logodds = lo


class LocAwareCore(FusionCore):
    """``FusionCore`` whose fusion step uses ``soft_evidence`` (reset or predict tracking).

    ``sigma_scale`` multiplies the filter's σ before blurring. 0.5, chosen on a tuning run
    (seed 1, 40 s, σ = 2 m, six agents; never on the reported seed 42): at 1.0 the blur costs
    more recall than it buys precision, at 0.25 it does almost nothing.
    """

    sigma_scale: float = 0.5

    def __init__(self, config, static_occluders=None, sigma_scale: float | None = None) -> None:
        super().__init__(config, static_occluders)
        if sigma_scale is not None:
            self.sigma_scale = float(sigma_scale)

    def step(self, t_ns, agents):
        from cp_fusion_server.core import fuse_logodds

        out = super().step(t_ns, agents)
        res = self.spec.resolution
        if self.config.tracking_mode == "predict":
            # the core's posterior = its prior + the binary evidence: recover the prior, add
            # the soft evidence instead, and make that the remembered posterior
            models = [self.model_for(v.station_id) for v in out.views]
            lo = np.asarray(out.logodds, dtype=np.float64) - fuse_logodds(self.spec, out.views, models)
        else:
            lo = np.zeros(self.spec.shape, dtype=np.float64)
        for i, v in enumerate(out.views):
            if v.labels.size == 0:
                continue
            cov = out.covariances[i][:2, :2]
            sigma = float(math.sqrt(max(np.linalg.eigvalsh(cov).max(), 0.0)))
            m = self.model_for(v.station_id)
            lo[v.window] += soft_evidence(v.labels, self.sigma_scale * sigma / res, m.p_m1_given_a1, m.p_m1_given_a0)
        if self.config.tracking_mode == "predict":
            self.tracker.commit(t_ns, lo)
        _set_logodds(out, lo)
        out.probability = logodds_to_prob(lo)
        out.uncertain = uncertain_mask(lo, self.config.uncertainty_band)
        return out


# ------------------------------------------------------------------------------ registration
def shift_view(v, dr: int, dc: int, spec):
    """The view translated by (dr, dc) cells, its window clipped to the grid."""
    from dataclasses import replace

    h, w = v.labels.shape
    r0, c0 = v.r0 + dr, v.c0 + dc
    rr0, cc0 = max(r0, 0), max(c0, 0)
    rr1, cc1 = min(r0 + h, spec.height), min(c0 + w, spec.width)
    if rr1 <= rr0 or cc1 <= cc0:
        lab = np.zeros((0, 0), dtype=np.uint8)
        rr0 = cc0 = 0
    else:
        lab = v.labels[rr0 - r0 : rr1 - r0, cc0 - c0 : cc1 - c0]
    orow, ocol = v.occ_rows + dr, v.occ_cols + dc
    ok = (orow >= rr0) & (orow < rr0 + lab.shape[0]) & (ocol >= cc0) & (ocol < cc0 + lab.shape[1])
    erow, ecol = v.ego_rows + dr, v.ego_cols + dc
    eok = spec.inside(erow, ecol)
    return replace(v, r0=rr0, c0=cc0, labels=lab, occ_rows=orow[ok], occ_cols=ocol[ok],
                   ego_rows=erow[eok], ego_cols=ecol[eok])


def _evidence(v, m) -> np.ndarray:
    lab = v.labels
    return np.where(lab == VISIBLE_OCCUPIED, m.l_occ, np.where(lab == INVISIBLE, 0.0, m.l_free)).astype(np.float32)


def best_shift(labels: np.ndarray, others: np.ndarray, s: int, min_gain: float,
               free_weight: float = 0.5) -> tuple[int, int, float]:
    """Shift (dr, dc) in [-s, s]² of an agent's window that best puts its occupied cells on
    the others' evidence and keeps its free cells off the others' occupied claims:
    score(d) = Σ O(x − d)·others(x) − w·Σ F(x − d)·max(others(x), 0) (cv2.matchTemplate).
    ``others`` is the window padded by s on every side. Free-on-free agreement is deliberately
    not rewarded (it would pull views toward more FoV overlap, not toward aligned objects).
    Zero unless the best beats the unshifted score by ``min_gain`` (flat or ambiguous scores
    keep the filter's pose)."""
    occ = (labels == VISIBLE_OCCUPIED).astype(np.float32)
    if not occ.any():
        return 0, 0, 0.0
    score = cv2.matchTemplate(others, occ, cv2.TM_CCORR)
    if free_weight > 0:
        free = (labels == 1).astype(np.float32)
        score -= free_weight * cv2.matchTemplate(np.maximum(others, 0), free, cv2.TM_CCORR)
    zero = float(score[s, s])
    r, c = np.unravel_index(int(np.argmax(score)), score.shape)
    best = float(score[r, c])
    if best - zero <= min_gain:
        return 0, 0, 0.0
    return int(r) - s, int(c) - s, best - zero


class RegisterCore(FusionCore):
    """Uncertainty-bounded grid registration + (optionally) soft evidence, around ``FusionCore``.

    After the core's own steps 1–2, each agent's label window is translated (whole cells) to
    agree best with the evidence of the *other* agents (correlation of its own log-odds
    evidence with the others' summed log-odds, clipped to ±``clip``), searching only within
    ±2σ of the agent's position uncertainty (σ = max(reported std, particle-filter σ); at most
    ``max_shift_m``) — so a well-localized agent is never moved and one whose view overlaps
    nobody's is left where its filter put it. Two rounds (the reference improves as the others
    are registered). Then step 3 (the paper's binary evidence, or ``soft_evidence`` with the
    residual σ) fuses the registered views. Unlike clustering detections (the paper's §III-B
    objection), registration needs no association and no vehicle count: it matches grids.
    """

    def __init__(self, config, static_occluders=None, max_shift_m: float = 3.0, rounds: int = 2,
                 clip: float = 3.0, soft: bool = False, min_gain: float = 5.0) -> None:
        super().__init__(config, static_occluders)
        self.max_shift_m, self.rounds, self.clip, self.soft, self.min_gain = max_shift_m, rounds, clip, soft, min_gain
        self.last_shifts: dict[int, tuple[int, int]] = {}

    def step(self, t_ns, agents):
        from cp_fusion_server.core import fuse_logodds

        out = super().step(t_ns, agents)
        spec = self.spec
        res = spec.resolution
        rep = {}
        for a in agents:
            rep[a.station_id] = float(a.pos_std)
        views = list(out.views)
        models = [self.model_for(v.station_id) for v in views]
        sig = []
        for i, v in enumerate(views):
            cov = out.covariances[i][:2, :2]
            pf = float(math.sqrt(max(np.linalg.eigvalsh(cov).max(), 0.0)))
            sig.append(max(pf, rep.get(v.station_id, 0.0)))
        base = list(views)
        shifts = [(0, 0)] * len(views)
        if len(views) >= 2:
            for _ in range(self.rounds):
                total = fuse_logodds(spec, views, models).astype(np.float32)
                new = []
                for i, v in enumerate(base):
                    s = int(min(math.floor(2 * sig[i] / res), math.floor(self.max_shift_m / res)))
                    if s < 1 or base[i].labels.size == 0:
                        new.append(views[i])
                        continue
                    cur = views[i]
                    # others' evidence = total − this agent's current contribution
                    others_full = total.copy()
                    if cur.labels.size:
                        others_full[cur.window] -= _evidence(cur, models[i])
                    h, w = v.labels.shape
                    pad = np.zeros((h + 2 * s, w + 2 * s), dtype=np.float32)
                    r0, c0 = v.r0 - s, v.c0 - s
                    gr0, gc0 = max(r0, 0), max(c0, 0)
                    gr1, gc1 = min(r0 + h + 2 * s, spec.height), min(c0 + w + 2 * s, spec.width)
                    pad[gr0 - r0 : gr1 - r0, gc0 - c0 : gc1 - c0] = others_full[gr0:gr1, gc0:gc1]
                    np.clip(pad, -self.clip, self.clip, out=pad)
                    dr, dc, _ = best_shift(v.labels, pad, s, self.min_gain)
                    shifts[i] = (dr, dc)
                    new.append(shift_view(v, dr, dc, spec) if (dr or dc) else v)
                views = new
        self.last_shifts = {v.station_id: sh for v, sh in zip(base, shifts)}
        if self.soft:
            lo = np.zeros(spec.shape, dtype=np.float64)
            for i, v in enumerate(views):
                if v.labels.size:
                    m = models[i]
                    resid = 0.5 * res  # registration works in whole cells: ±½ cell remains
                    lo[v.window] += soft_evidence(v.labels, resid / res, m.p_m1_given_a1, m.p_m1_given_a0)
        else:
            lo = fuse_logodds(spec, views, models)
        joint = np.zeros(spec.shape, dtype=bool)
        for v in views:
            if v.labels.size:
                joint[v.window] |= v.labels > 0
        out.views = views
        _set_logodds(out, lo)
        out.probability = logodds_to_prob(lo)
        out.uncertain = uncertain_mask(lo, self.config.uncertainty_band)
        out.joint_fov = joint
        return out


# ------------------------------------------------------------------------ cooperative localization
def cooperative_fix(agents: list, gate_sigma: float = 3.0, obj_std: float = 0.3, passes: int = 2) -> list:
    """Each agent's position report fused with the other agents' detections of it.

    Agent j perceives agent k as an object placed through j's own pose, so j's error is
    independent of k's: the detection nearest to k's position estimate (gated at
    ``gate_sigma``·√(σk² + σj² + σobj²), re-gated around the fused estimate on the second pass)
    is a second measurement of k with std √(σj² + σobj²). Inverse-variance weighting gives the
    fused position and its std; k's objects move with it (they were placed through k's pose).
    No clustering and no vehicle count: one gated nearest neighbour per (observer, agent).
    """
    from dataclasses import replace

    out = []
    for k in agents:
        sk = max(float(k.pos_std), 0.05)
        fx, fy, fs = float(k.x), float(k.y), sk
        for _ in range(passes):
            sx, sy, sw = k.x / sk**2, k.y / sk**2, 1.0 / sk**2
            for j in agents:
                if j.station_id == k.station_id:
                    continue
                o = np.asarray(j.objects).reshape(-1, 8)
                if len(o) == 0:
                    continue
                sj2 = max(float(j.pos_std), 0.05) ** 2 + obj_std**2
                d = np.hypot(o[:, 0] - fx, o[:, 1] - fy)
                i = int(np.argmin(d))
                if d[i] <= gate_sigma * math.sqrt(fs**2 + sj2):
                    sx += o[i, 0] / sj2
                    sy += o[i, 1] / sj2
                    sw += 1.0 / sj2
            fx, fy, fs = sx / sw, sy / sw, 1.0 / math.sqrt(sw)
        dx, dy = fx - float(k.x), fy - float(k.y)
        objs = np.array(k.objects, dtype=np.float64).reshape(-1, 8)
        objs[:, 0] += dx
        objs[:, 1] += dy
        out.append(replace(k, x=fx, y=fy, pos_std=fs if fs < sk else sk, objects=objs))
    return out


class CoopLocCore(FusionCore):
    """``FusionCore`` fed with ``cooperative_fix``-ed reports (then the paper's steps 1–5)."""

    def step(self, t_ns, agents):
        latest: dict = {}
        for a in agents:
            if a.station_id not in latest or a.t_ns >= latest[a.station_id].t_ns:
                latest[a.station_id] = a
        return super().step(t_ns, cooperative_fix([latest[s] for s in sorted(latest)]))


class CoopLocAwareCore(LocAwareCore):
    """Cooperative localization (``cooperative_fix``) + the soft-evidence sensor model."""

    def step(self, t_ns, agents):
        latest: dict = {}
        for a in agents:
            if a.station_id not in latest or a.t_ns >= latest[a.station_id].t_ns:
                latest[a.station_id] = a
        return super().step(t_ns, cooperative_fix([latest[s] for s in sorted(latest)]))


# ------------------------------------------------------------------ calibrated soft evidence
#: bins of the soft-evidence feature: (label free | occupied) × q in NB_Q equal bins
NB_Q = 10
N_BINS = 2 * NB_Q


def _pf_sigma(cov) -> float:
    """1σ position semi-axis of a particle covariance (its largest eigenvalue's root)."""
    return float(math.sqrt(max(np.linalg.eigvalsh(np.asarray(cov)[:2, :2]).max(), 0.0)))


def soft_bins(labels: np.ndarray, sigma_cells: float, min_sigma_cells: float = 0.25) -> np.ndarray:
    """Feature bin of every cell of one agent's window (int16, labels' shape; −1 invisible).

    The feature is (label, q): q = G_σ * O as in ``soft_evidence`` but with the *full* 1σ of the
    agent's position uncertainty (the probability that the cell lies in what the agent perceives,
    given its pose uncertainty), and the cell's own label (free / occupied). Bin = label·NB_Q +
    ⌊q·NB_Q⌋ (q = 1 in the top bin)."""
    occ = (labels == VISIBLE_OCCUPIED).astype(np.float32)
    if sigma_cells > min_sigma_cells:
        k = int(2 * math.ceil(3 * sigma_cells) + 1)
        q = cv2.GaussianBlur(occ, (k, k), sigmaX=sigma_cells, sigmaY=sigma_cells, borderType=cv2.BORDER_CONSTANT)
    else:
        q = occ
    qb = np.minimum((np.clip(q, 0.0, 1.0) * NB_Q).astype(np.int16), NB_Q - 1)
    b = qb + NB_Q * (labels == VISIBLE_OCCUPIED)
    b[labels == INVISIBLE] = -1
    return b.astype(np.int16)


def calibrated_table(n_occ: np.ndarray, n_free: np.ndarray, pool_free: bool = False) -> np.ndarray:
    """Per-bin log-likelihood ratio log P(bin | A=1) / P(bin | A=0) from calibration counts
    (Laplace +1 per bin, so an empty bin carries ~no information). ``pool_free``: every
    free-labelled bin gets the ratio of the free label as a whole (a binary free measurement)."""
    n1 = np.asarray(n_occ, dtype=np.float64) + 1.0
    n0 = np.asarray(n_free, dtype=np.float64) + 1.0
    t = np.log(n1 / n1.sum()) - np.log(n0 / n0.sum())
    if pool_free:
        t[:NB_Q] = math.log(n1[:NB_Q].sum() / n1.sum()) - math.log(n0[:NB_Q].sum() / n0.sum())
    return t


def calibrated_evidence(labels: np.ndarray, sigma_cells: float, table: np.ndarray) -> np.ndarray:
    """Per-cell log-odds increments of one agent's window under a calibrated bin table."""
    b = soft_bins(labels, sigma_cells)
    return np.where(b >= 0, np.asarray(table, dtype=np.float64)[np.maximum(b, 0)], 0.0)


class CalSoftCore(FusionCore):
    """``FusionCore`` whose step 3 uses a *calibrated* soft-evidence model (reset tracking).

    The paper assumes "a known individual perception model". With localization noise the
    model that matters is the one in the map frame, through the agent's estimated pose, and it
    depends on where a cell lies relative to what the agent perceives: a cell labelled occupied
    in the middle of a perceived box is almost surely occupied, one on its outline often is not,
    and a free cell right next to a box is doubtful. ``soft_bins`` describes each labelled cell by
    (label, q) with q the full-σ blur of the occupied labels; ``table`` holds the measured
    log-likelihood ratio of each bin (``calibrate_soft_model`` in the runner: a separate
    calibration run, seed + 1000, at the agent's reported noise level, same localization). Each
    visible cell adds table[bin]; invisible cells add 0 (the paper's rule). No tuned parameter:
    the blur width is the filter's own σ and the weights are measured, not chosen.

    Two measured facts shape the variants (runner: ``calsoft``, ``calocc``, ``+prior``):

    * Free cells next to a perceived box are, per agent, evidence *for* occupancy (a misplaced
      car). But every agent that sees the car puts such a halo round it, so summing them across
      agents counts one cause many times (naive Bayes' independence fails) and fills the halo
      with false positives. ``calocc`` therefore keeps the graded table for occupied claims
      only and gives every free label the measured ratio of the free label as a whole
      (``calibrated_table(pool_free=True)``): a binary free measurement, as in the paper.
    * With measured likelihoods, p > ½ is the Bayes decision only with the real base rate.
      ``prior_logodds`` (``+prior``) adds the measured log-odds of occupancy among labelled
      AOI cells on the calibration run (≈ −2.6) to every cell in the joint FoV, i.e. the
      posterior P(A | labels) with the measured prior instead of the paper's ½. A single
      agent's claim on the outline of its box (bin ratio ≈ +2.3) then no longer beats the
      prior, one from the middle of a box (≈ +5.7) does; cells outside every FoV keep ½.
    """

    def __init__(self, config, static_occluders=None, table: np.ndarray | None = None,
                 prior_logodds: float = 0.0) -> None:
        super().__init__(config, static_occluders)
        if table is None:
            raise ValueError("CalSoftCore needs a calibrated table (runner.calibrate_soft_model)")
        self.table = np.asarray(table, dtype=np.float64)
        self.prior_logodds = float(prior_logodds)

    def step(self, t_ns, agents):
        out = super().step(t_ns, agents)
        res = self.spec.resolution
        lo = np.zeros(self.spec.shape, dtype=np.float64)
        for i, v in enumerate(out.views):
            if v.labels.size == 0:
                continue
            lo[v.window] += calibrated_evidence(v.labels, _pf_sigma(out.covariances[i]) / res, self.table)
        if self.prior_logodds:
            lo[out.joint_fov] += self.prior_logodds
        _set_logodds(out, lo)
        out.probability = logodds_to_prob(lo)
        out.uncertain = uncertain_mask(lo, self.config.uncertainty_band)
        return out
