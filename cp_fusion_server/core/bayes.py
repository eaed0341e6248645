"""Step 3: Bayesian fusion of the agents' labels in log-odds (paper §III-B step 3).

Each agent k has a forward sensor model: P(M=1|A=1) and P(M=1|A=0) (the other two are their
complements). In log-odds the paper's recursion is a sum: for a cell labelled occupied by k the
update is l_occ = log(P(M=1|A=1) / P(M=1|A=0)); labelled free, l_free = log(P(M=0|A=1) /
P(M=0|A=0)); invisible, 0 (the paper's "equal probabilities"), so cells outside every FoV keep
their prior *exactly*.

Order invariance is made exact, not approximate: agents sharing a sensor model are reduced to
integer counts of occupied / free labels per cell (integer sums do not depend on order), and the
groups are summed in a fixed order (sorted by their log-odds pair). So any permutation of the
agents gives a bit-identical grid. The counts are also what check 2.2 needs, so they are computed
once and shared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from cp_schemas.geometry.grid import GridSpec

from . import parallel
from .fov import AgentView

__all__ = [
    "SensorModel",
    "LabelCounts",
    "count_labels",
    "fuse_logodds",
    "fused_from_counts",
    "logodds_from_counts",
    "logodds_to_prob",
    "prob_to_logodds",
]


class SensorModel(BaseModel):
    """Forward sensor model of one agent (or sensor type): the paper's four probabilities."""

    model_config = ConfigDict(frozen=True)

    p_m1_given_a1: float = Field(0.9, gt=0, lt=1, description="P(M=1|A=1), detection probability")
    p_m1_given_a0: float = Field(0.1, gt=0, lt=1, description="P(M=1|A=0), false-alarm probability")

    def __init__(self, *args: float, **kwargs: float) -> None:
        """Also positional: ``SensorModel(p_m1_given_a1, p_m1_given_a0)``."""
        names = ("p_m1_given_a1", "p_m1_given_a0")
        if len(args) > len(names):
            raise TypeError("SensorModel takes at most 2 positional arguments")
        kwargs.update(zip(names, args))
        super().__init__(**kwargs)

    @model_validator(mode="after")
    def _informative(self) -> SensorModel:
        if self.p_m1_given_a1 < self.p_m1_given_a0:
            raise ValueError("P(M=1|A=1) must not be below P(M=1|A=0)")
        return self

    @property
    def p_m0_given_a1(self) -> float:
        return 1.0 - self.p_m1_given_a1

    @property
    def p_m0_given_a0(self) -> float:
        return 1.0 - self.p_m1_given_a0

    @property
    def l_occ(self) -> float:
        """Log-odds increment of a cell the agent labels occupied."""
        return math.log(self.p_m1_given_a1 / self.p_m1_given_a0)

    @property
    def l_free(self) -> float:
        """Log-odds increment (negative) of a cell the agent labels free."""
        return math.log(self.p_m0_given_a1 / self.p_m0_given_a0)

    def softened(self, w: float) -> SensorModel:
        """Model pulled toward 0.5 (no information) by trust ``w`` in [0, 1]: p' = 0.5 + w(p − 0.5)."""
        w = min(max(float(w), 0.0), 1.0)
        if w == 1.0:
            return self
        a1 = 0.5 + w * (self.p_m1_given_a1 - 0.5)
        a0 = 0.5 + w * (self.p_m1_given_a0 - 0.5)
        return SensorModel(p_m1_given_a1=a1, p_m1_given_a0=a0)


@dataclass
class LabelCounts:
    """Per-cell numbers of agents labelling a cell occupied / free, over the window (r0, c0).."."""

    r0: int
    c0: int
    n_occ: np.ndarray  # uint8 (uint16 for 256+ agents)
    n_free: np.ndarray

    @property
    def window(self) -> tuple[slice, slice]:
        h, w = self.n_occ.shape
        return slice(self.r0, self.r0 + h), slice(self.c0, self.c0 + w)

    @property
    def fast(self) -> bool:
        """True when the counts are uint8 (fewer than 256 agents): table look-ups apply."""
        return self.n_occ.dtype == np.uint8

    @property
    def occ_flat(self) -> np.ndarray:
        """Flat window indices of the cells some agent labels occupied (computed once)."""
        if getattr(self, "_occ_flat", None) is None:
            if self.fast and self.n_occ.size:  # OpenCV's scan (row-major, as flatnonzero) is ~2x faster
                found = cv2.findNonZero(self.n_occ)
                pts = np.zeros((0, 2), np.int32) if found is None else np.asarray(found).reshape(-1, 2)
                self._occ_flat: np.ndarray = pts[:, 1].astype(np.intp) * self.n_occ.shape[1] + pts[:, 0]
            else:
                self._occ_flat = np.flatnonzero(self.n_occ)
        return self._occ_flat

    def lookup(self, table: np.ndarray) -> np.ndarray:
        """``table[n_occ, n_free]`` at every cell of the window (table 256×256).

        Every per-cell quantity that depends only on the two counts (posterior log-odds and
        probability in reset mode, the uncertain mask, the joint FoV, conflict cells) is a look-up.
        Occupied claims are sparse, so it is one ``cv2.LUT`` pass over ``n_free`` with the
        ``n_occ = 0`` row, then a sparse fix-up of the cells with occupied claims.
        """
        if not self.fast:
            direct: np.ndarray = table[self.n_occ, self.n_free]
            return direct
        is_bool = table.dtype == bool
        row0 = np.ascontiguousarray(table[0].view(np.uint8) if is_bool else table[0])
        out = np.zeros(self.n_free.shape, dtype=row0.dtype)
        h = out.shape[0]
        n = min(parallel.threads(), out.size // 2**18, h)  # bands of rows on threads (0: empty)
        edges = np.linspace(0, h, max(n, 1) + 1).astype(int).tolist() if out.size else []
        parallel.map_ordered(
            lambda b: cv2.LUT(self.n_free[b[0] : b[1]], row0, dst=out[b[0] : b[1]]),
            list(zip(edges[:-1], edges[1:])),
            2,
        )
        idx = self.occ_flat
        if len(idx):
            flat = out.reshape(-1)
            flat[idx] = (table.view(np.uint8) if is_bool else table)[
                self.n_occ.reshape(-1)[idx], self.n_free.reshape(-1)[idx]
            ]
        return out.view(bool) if is_bool else out

    def conflict_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """Global (rows, cols), row-major sorted, of the cells labelled occupied by some agent
        and free by another: the only cells where checks 2.1 / 2.2 can fire."""
        h, w = self.n_occ.shape
        if self.fast:
            idx = self.occ_flat
            idx = idx[self.n_free.reshape(-1)[idx] > 0]
        else:
            idx = np.flatnonzero((self.n_occ > 0) & (self.n_free > 0))
        return idx // max(w, 1) + self.r0, idx % max(w, 1) + self.c0


def _bbox(views: list[AgentView], spec: GridSpec) -> tuple[int, int, int, int]:
    # an agent whose sensor window misses the grid has an empty view whose (r0, c0) may lie
    # off the grid: it must not stretch the union box past the grid's edge
    views = [v for v in views if v.labels.size]
    if not views:
        return 0, 0, 0, 0
    r0 = min(v.r0 for v in views)
    c0 = min(v.c0 for v in views)
    r1 = max(v.r0 + v.labels.shape[0] for v in views)
    c1 = max(v.c0 + v.labels.shape[1] for v in views)
    return r0, c0, r1, c1


def count_labels(spec: GridSpec, views: list[AgentView], full: bool = False) -> LabelCounts:
    """Occupied / free label counts over the views' union bounding box (or the full grid)."""
    r0, c0, r1, c1 = (0, 0, spec.height, spec.width) if full else _bbox(views, spec)
    # uint8 with OpenCV's masked saturating add is several times faster than numpy on uint16;
    # exact while fewer than 256 agents can overlap, which len(views) < 256 guarantees.
    # Visible cells are counted densely (the label itself is the mask: no compare needed);
    # occupied cells sparsely (fancy-index += counts a repeated cell once, as wanted).
    small = len(views) < 256
    dtype = np.uint8 if small else np.uint16
    n_vis = np.zeros((r1 - r0, c1 - c0), dtype=dtype)
    n_occ = np.zeros((r1 - r0, c1 - c0), dtype=dtype)

    def count_band(band: tuple[int, int]) -> None:
        # the visible counts of rows b0..b1 of the window (bands on threads: disjoint rows)
        b0, b1 = band
        for v in views:
            h, w = v.labels.shape
            lo, hi = max(v.r0 - r0, b0), min(v.r0 - r0 + h, b1)
            if hi <= lo or w == 0:
                continue
            lab = v.labels[lo - (v.r0 - r0) : hi - (v.r0 - r0)]
            sl = (slice(lo, hi), slice(v.c0 - c0, v.c0 - c0 + w))
            if small:
                cv2.add(n_vis[sl], 1, dst=n_vis[sl], mask=lab)
            else:
                n_vis[sl] += lab > 0

    n_bands = max(1, min(parallel.threads(), (r1 - r0) // 64))
    edges = np.linspace(0, r1 - r0, n_bands + 1).astype(int).tolist()
    parallel.map_ordered(count_band, list(zip(edges[:-1], edges[1:])), 2)
    for v in views:
        # flat 1-D fancy index: about 3x faster than a 2-D (rows, cols) one
        lin = (v.occ_rows - r0).astype(np.intp) * n_occ.shape[1] + (v.occ_cols - c0)
        n_occ.reshape(-1)[lin] += 1
    n_free = n_vis - n_occ
    return LabelCounts(r0, c0, n_occ, n_free)


def fuse_logodds(
    spec: GridSpec,
    views: list[AgentView],
    models: list[SensorModel],
    prior_logodds: np.ndarray | None = None,
    counts: LabelCounts | None = None,
) -> np.ndarray:
    """Posterior log-odds grid (float64, H×W) = prior + Σ_k l_k(label_k).

    ``counts``, if given, must be the counts of exactly ``views``; it is reused when all agents
    share one sensor model (the common case), saving a second pass.
    """
    lo = np.zeros(spec.shape, dtype=np.float64) if prior_logodds is None else np.array(prior_logodds, dtype=np.float64)
    if len(views) != len(models):
        raise ValueError("one sensor model per view")
    groups: dict[tuple[float, float], list[AgentView]] = {}
    for v, m in zip(views, models):
        groups.setdefault((m.l_occ, m.l_free), []).append(v)
    for key in sorted(groups):
        l_occ, l_free = key
        members = groups[key]
        if counts is not None and len(groups) == 1:
            c = counts
        else:
            c = count_labels(spec, members)
        sl = c.window
        if c.n_occ.size == 0:
            continue
        if c.fast:  # table look-up: the same float64 expression, bit-identical
            inc = c.lookup(_count_tables(l_occ, l_free, 0.0)[0])
        else:  # float64 throughout (OpenCV's addWeighted rounds through float32: not exact enough)
            inc = np.multiply(c.n_occ, l_occ, dtype=np.float64)
            inc += np.multiply(c.n_free, l_free, dtype=np.float64)
        if prior_logodds is None and len(groups) == 1:
            lo[sl] = inc
        else:
            lo[sl] += inc
    return lo


@lru_cache(maxsize=64)
def _count_tables(l_occ: float, l_free: float, band: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """256×256 tables [n_occ, n_free] of log-odds, probability and uncertainty (cached: the
    sensor models rarely change)."""
    a = np.arange(256, dtype=np.float64)
    t_lo = np.multiply(a[:, None], l_occ) + np.multiply(a[None, :], l_free)
    t_p = logodds_to_prob(t_lo)
    t_u = uncertain_mask(t_lo, band)
    for t in (t_lo, t_p, t_u):
        t.setflags(write=False)
    return t_lo, t_p, t_u


def fused_from_counts(
    spec: GridSpec, counts: LabelCounts, model: SensorModel, band: float
) -> tuple[np.ndarray, np.ndarray]:
    """Reset-mode fusion when every agent shares one sensor model: ``(prob, uncertain)``.

    Bit-identical to ``logodds_to_prob(fuse_logodds(...))`` and ``uncertain_mask`` (the table
    entries are the same float64 expression a·l_occ + b·l_free), but one gather per output
    instead of several passes over the grid. The log-odds grid itself is
    ``logodds_from_counts`` (computed only when someone asks for it).
    """
    _, t_p, t_u = _count_tables(model.l_occ, model.l_free, float(band))
    if counts.n_occ.shape == spec.shape:
        return counts.lookup(t_p), counts.lookup(t_u)
    p = np.full(spec.shape, 0.5, dtype=np.float32)
    u = np.full(spec.shape, band > 0, dtype=bool)
    if counts.n_occ.size:
        sl = counts.window
        p[sl] = counts.lookup(t_p)
        u[sl] = counts.lookup(t_u)
    return p, u


def logodds_from_counts(spec: GridSpec, counts: LabelCounts, model: SensorModel) -> np.ndarray:
    """Posterior log-odds (float64 H×W, prior 0) from the counts, for one shared sensor model."""
    t_lo = _count_tables(model.l_occ, model.l_free, 0.0)[0]
    if counts.n_occ.shape == spec.shape:
        return counts.lookup(t_lo)
    lo = np.zeros(spec.shape, dtype=np.float64)
    if counts.n_occ.size:
        lo[counts.window] = counts.lookup(t_lo)
    return lo


def logodds_to_prob(lo: np.ndarray) -> np.ndarray:
    """Probability grid float32 from log-odds (computed in float32: the output precision)."""
    lo32 = np.asarray(lo, dtype=np.float32)
    out = np.asarray(cv2.exp(np.negative(lo32)), dtype=np.float32)  # already float32: no copy
    out += 1.0
    np.reciprocal(out, out=out)
    return out


def prob_to_logodds(p: np.ndarray | float) -> np.ndarray:
    """Log-odds of probability ``p``."""
    p = np.asarray(p, dtype=np.float64)
    lo: np.ndarray = np.log(p / (1.0 - p))
    return lo


def uncertain_mask(logodds: np.ndarray, band: float) -> np.ndarray:
    """Cells with |p − 0.5| < band, computed on log-odds (monotone, no sigmoid needed)."""
    if band <= 0:
        return np.zeros(logodds.shape, dtype=bool)
    if band >= 0.5:
        return np.ones(logodds.shape, dtype=bool)
    lim = float(prob_to_logodds(0.5 + band))
    inside: np.ndarray = np.abs(logodds) < lim
    return inside


def window_outputs(lo: np.ndarray, sl: tuple[slice, slice], band: float) -> tuple[np.ndarray, np.ndarray]:
    """Probability and uncertain mask of a log-odds grid that is 0 outside the window ``sl``:
    computed on the window, the rest filled with the values of 0 (the same functions)."""
    zero = np.zeros(64)
    prob = np.full(lo.shape, logodds_to_prob(zero)[0], dtype=np.float32)
    unc = np.full(lo.shape, uncertain_mask(zero, band)[0], dtype=bool)
    prob[sl] = logodds_to_prob(lo[sl])
    unc[sl] = uncertain_mask(lo[sl], band)
    return prob, unc


def accumulate(dst: np.ndarray, inc: np.ndarray) -> None:
    """``dst += inc`` in place: OpenCV's add on float64 (the same IEEE sums, ~3x faster than
    numpy's on a window of a larger grid)."""
    if dst.dtype == inc.dtype == np.float64 and dst.shape == inc.shape:
        cv2.add(dst, inc, dst=dst)
    else:
        dst += inc
