"""Step 5: online reliability indicators (paper §III-C).

Per agent:

* **localization**: √(largest eigenvalue) of the particle position covariance (1σ semi-major
  axis of the uncertainty ellipse, metres) against a threshold.
* **self-contradiction**: perceived objects none of whose cells is *covered* by the agent's own
  sensors from its estimated pose (outside range or sector, or behind a static occluder; the
  agent's other objects do not count as occluders, since the agent claims to see them). Counted
  as objects and as claimed-but-uncovered cells. Partly visible objects (at the range edge,
  peeking round a corner) are not contradictions.
* **check 2.1**: cells of the agent's own footprint (which it claims occupied) that other agents
  label visible-free; split one-vs-one / one-vs-more and per other agent.
* **check 2.2**: cells where the agent's label (occupied / free) disagrees with other agents'
  labels; per cell, the agent disagrees with exactly one other (one-vs-one) or with two or more
  (one-vs-more); ``against`` gives the cells shared with each other agent. ``outvoted`` counts
  cells where more agents disagree with it than agree (itself included): that is the stronger
  indication of which side is wrong, and what trust weighting uses.

Per grid: the uncertain-cell map |p − 0.5| < band and its fraction (of the grid and of the joint
FoV).

Conflicts can only be where some agent says occupied and another free, so the dense work is two
compares over the count grids; the per-agent work is on that (small) conflict set, stacked as a
K×C label matrix, and the pairwise ``against`` table is two small matrix products.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .bayes import LabelCounts, prob_to_logodds
from .fov import VISIBLE_FREE, VISIBLE_OCCUPIED, AgentView
from .grid import GridSpec

__all__ = ["ReliabilityReport", "assess", "uncertain_mask"]


@dataclass
class ReliabilityReport:
    """Everything the checks found about one agent, readable by a person via ``describe()``."""

    station_id: int
    pos_sigma: float = 0.0
    cov_threshold: float = 0.5
    n_objects: int = 0
    visible_cells: int = 0
    self_contradicting_objects: list[int] = field(default_factory=list)
    self_contradiction_cells: int = 0
    check21_cells: int = 0
    check21_one_vs_one: int = 0
    check21_one_vs_more: int = 0
    check21_against: dict[int, int] = field(default_factory=dict)
    check22_cells: int = 0
    check22_one_vs_one: int = 0
    check22_one_vs_more: int = 0
    check22_against: dict[int, int] = field(default_factory=dict)
    outvoted_cells: int = 0
    tied_cells: int = 0
    trust_weight: float = 1.0

    @property
    def localization_ok(self) -> bool:
        return self.pos_sigma <= self.cov_threshold

    @property
    def flags(self) -> list[str]:
        """Names of the checks this agent failed."""
        out = []
        if not self.localization_ok:
            out.append("localization")
        if self.self_contradicting_objects:
            out.append("self_contradiction")
        if self.check21_cells:
            out.append("check_2_1")
        if self.check22_cells:
            out.append("check_2_2")
        return out

    @property
    def ok(self) -> bool:
        return not self.flags

    def describe(self) -> str:
        """Short text: which check, how many cells, against whom."""
        head = f"agent {self.station_id}: " + ("OK" if self.ok else "FAILED " + ", ".join(self.flags))
        lines = [head]
        lines.append(
            f"  localization: sigma {self.pos_sigma:.3f} m (threshold {self.cov_threshold:.3f} m) "
            + ("ok" if self.localization_ok else "UNRELIABLE")
        )
        if self.self_contradicting_objects:
            lines.append(
                f"  self-contradiction: {len(self.self_contradicting_objects)} of {self.n_objects} objects "
                f"(indices {self.self_contradicting_objects}) outside its own estimated FoV, "
                f"{self.self_contradiction_cells} claimed cells not covered"
            )
        if self.check21_cells:
            lines.append(
                f"  check 2.1: {self.check21_cells} cells of its own footprint seen free by others "
                f"({self.check21_one_vs_one} one-vs-one, {self.check21_one_vs_more} one-vs-more); against "
                + _fmt_against(self.check21_against)
            )
        if self.check22_cells:
            lines.append(
                f"  check 2.2: {self.check22_cells} conflicting cells in overlapping FoVs "
                f"({self.check22_one_vs_one} one-vs-one, {self.check22_one_vs_more} one-vs-more, "
                f"outvoted on {self.outvoted_cells}); against " + _fmt_against(self.check22_against)
            )
        if self.trust_weight < 1.0:
            lines.append(f"  trust weight {self.trust_weight:.3f}")
        return "\n".join(lines)


def _fmt_against(d: dict[int, int]) -> str:
    return ", ".join(f"agent {k}: {v} cells" for k, v in sorted(d.items(), key=lambda kv: (-kv[1], kv[0]))) or "-"


def uncertain_mask(logodds: np.ndarray, band: float) -> np.ndarray:
    """Cells with |p − 0.5| < band, computed on log-odds (monotone, no sigmoid needed)."""
    if band <= 0:
        return np.zeros(logodds.shape, dtype=bool)
    if band >= 0.5:
        return np.ones(logodds.shape, dtype=bool)
    lim = float(prob_to_logodds(0.5 + band))
    return np.abs(logodds) < lim


def assess(
    spec: GridSpec,
    views: list[AgentView],
    pos_sigmas: list[float],
    counts: LabelCounts,
    cov_threshold: float,
) -> list[ReliabilityReport]:
    """Run checks (a)–(d) for all agents; returns one report per view, in the views' order."""
    k = len(views)
    reports = []
    for v, s in zip(views, pos_sigmas):
        bad = np.flatnonzero((v.obj_cells > 0) & (v.obj_covered == 0))
        reports.append(
            ReliabilityReport(
                station_id=v.station_id,
                pos_sigma=float(s),
                cov_threshold=cov_threshold,
                n_objects=len(v.obj_cells),
                visible_cells=v.n_visible,
                self_contradicting_objects=[int(i) for i in bad],
                self_contradiction_cells=int((v.obj_cells - v.obj_covered).sum()),
            )
        )
    if k < 2 or counts.n_occ.size == 0:
        return reports
    conf = (counts.n_occ > 0) & (counts.n_free > 0)
    cr, cc = np.nonzero(conf)
    if len(cr) == 0:
        return reports
    cr = cr + counts.r0
    cc = cc + counts.c0
    lab = np.stack([v.labels_at(cr, cc) for v in views])  # K×C
    occ = lab == VISIBLE_OCCUPIED
    free = lab == VISIBLE_FREE
    n_o = occ.sum(axis=0)
    n_f = free.sum(axis=0)
    dis = occ * n_f + free * n_o  # others disagreeing with k on each cell
    agree = occ * n_o + free * n_f  # agents agreeing, k included
    of = occ.astype(np.float32)
    ff = free.astype(np.float32)
    against = (of @ ff.T + ff @ of.T).astype(np.int64)  # K×K, symmetric
    lin = cr * spec.width + cc  # sorted (row-major nonzero)
    ids = [v.station_id for v in views]
    for i, (v, rep) in enumerate(zip(views, reports)):
        d = dis[i]
        rep.check22_cells = int(np.count_nonzero(d))
        rep.check22_one_vs_one = int(np.count_nonzero(d == 1))
        rep.check22_one_vs_more = int(np.count_nonzero(d >= 2))
        rep.outvoted_cells = int(np.count_nonzero(d > agree[i]))
        rep.tied_cells = int(np.count_nonzero((d > 0) & (d == agree[i])))
        rep.check22_against = {ids[j]: int(against[i, j]) for j in range(k) if j != i and against[i, j] > 0}
        if len(v.ego_rows):
            el = np.unique(v.ego_rows * spec.width + v.ego_cols)
            pos = np.searchsorted(lin, el)
            valid = pos < len(lin)
            pos_v = pos[valid]
            hit = pos_v[lin[pos_v] == el[valid]]
            hit = hit[occ[i, hit]]
            if len(hit):
                nf = n_f[hit]
                rep.check21_cells = int(np.count_nonzero(nf))
                rep.check21_one_vs_one = int(np.count_nonzero(nf == 1))
                rep.check21_one_vs_more = int(np.count_nonzero(nf >= 2))
                per = free[:, hit].sum(axis=1)
                rep.check21_against = {ids[j]: int(per[j]) for j in range(k) if j != i and per[j] > 0}
    return reports
