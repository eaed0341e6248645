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

Conflicts can only be where some agent says occupied and another free, and occupied claims are
sparse, so the conflict set comes from the count grids without a dense pass. The per-agent work
is on that (small) set, as sparse (agent, cell, label) entries; the pairwise ``against`` tables
are a join of the occupied and the free entries on the cell, so they cost the number of
disagreeing pairs, not agents² × cells.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cp_schemas.geometry.grid import GridSpec

from .bayes import LabelCounts
from .fov import VISIBLE_OCCUPIED, AgentView

__all__ = ["ReliabilityReport", "assess"]


@dataclass
class ReliabilityReport:
    """Everything the checks found about one agent, readable by a person via ``describe()``."""

    station_id: int
    pos_sigma: float = 0.0
    cov_threshold: float = 0.5
    n_objects: int = 0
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


def _pair_table(
    a_agent: np.ndarray, a_cell: np.ndarray, f_agent: np.ndarray, f_start: np.ndarray, n_f: np.ndarray, k: int
) -> np.ndarray:
    """K×K counts: for every entry (agent i, cell c) of the first list and every agent j that
    labels c free, one count at [i, j]. Expanded as flat pairs (a join on the cell), so the cost
    is the number of disagreeing pairs, not K·C·K."""
    reps = n_f[a_cell]
    total = int(reps.sum())
    if total == 0:
        return np.zeros((k, k), dtype=np.int64)
    first = np.repeat(f_start[a_cell], reps)
    j = f_agent[first + np.arange(total) - np.repeat(np.cumsum(reps) - reps, reps)]
    i = np.repeat(a_agent, reps)
    return np.bincount(i * k + j, minlength=k * k).reshape(k, k)


def assess(
    spec: GridSpec,
    views: list[AgentView],
    pos_sigmas: list[float],
    counts: LabelCounts,
    cov_threshold: float,
) -> list[ReliabilityReport]:
    """Run checks (a)–(d) for all agents; returns one report per view, in the views' order."""
    k = len(views)
    # self-contradiction for all agents at once: objects with cells, none of them covered
    n_objs = np.array([len(v.obj_cells) for v in views], dtype=np.int64)
    cells_all = np.concatenate([v.obj_cells for v in views]) if k else np.zeros(0, np.int64)
    cov_all = np.concatenate([v.obj_covered for v in views]) if k else np.zeros(0, np.int64)
    obj_start = np.cumsum(n_objs) - n_objs
    bad_all = np.flatnonzero((cells_all > 0) & (cov_all == 0))
    bad_owner = np.searchsorted(obj_start, bad_all, side="right") - 1
    bad_bounds = np.searchsorted(bad_owner, np.arange(k + 1))
    uncovered = np.bincount(np.repeat(np.arange(k), n_objs), weights=cells_all - cov_all, minlength=k)
    reports = []
    for i, (v, s) in enumerate(zip(views, pos_sigmas)):
        bad = (bad_all[bad_bounds[i] : bad_bounds[i + 1]] - obj_start[i]).tolist()
        reports.append(
            ReliabilityReport(
                station_id=v.station_id,
                pos_sigma=float(s),
                cov_threshold=cov_threshold,
                n_objects=int(n_objs[i]),
                self_contradicting_objects=bad,
                self_contradiction_cells=int(uncovered[i]),
            )
        )
    if k < 2 or counts.n_occ.size == 0:
        return reports
    cr, cc = counts.conflict_cells()
    if len(cr) == 0:
        return reports
    n_c = len(cr)
    # sparse (agent, conflict cell, label) entries for the cells each agent labels; conflict
    # cells are row-major sorted, so each agent's window is a contiguous run found by searchsorted
    e_c, e_l, e_n = [], [], []
    heights = np.array([v.labels.shape[0] for v in views], dtype=np.int64)
    r0s = np.array([v.r0 for v in views], dtype=np.int64)
    run_a = np.searchsorted(cr, r0s)
    run_b = np.searchsorted(cr, r0s + heights)
    for i, v in enumerate(views):
        a, b = int(run_a[i]), int(run_b[i])
        if b <= a:
            e_n.append(0)
            continue
        w = v.labels.shape[1]
        lc = cc[a:b] - v.c0
        ok = np.less(lc.view(np.uint64), w)  # 0 <= lc < w in one compare
        lin = (cr[a:b] - v.r0) * w + lc
        idx = np.flatnonzero(ok)
        lv = v.labels.reshape(-1)[lin[idx]]
        seen = lv.nonzero()[0]
        e_c.append(idx[seen] + a)
        e_l.append(lv[seen])
        e_n.append(len(seen))
    cell = np.concatenate(e_c)
    agent = np.repeat(np.arange(k), e_n)
    is_o = np.concatenate(e_l) == VISIBLE_OCCUPIED
    n_o = np.bincount(cell[is_o], minlength=n_c)
    n_f = np.bincount(cell[~is_o], minlength=n_c)
    dis = np.where(is_o, n_f[cell], n_o[cell])  # others disagreeing with the entry's agent
    agree = np.where(is_o, n_o[cell], n_f[cell])  # agents agreeing, itself included
    c22 = np.bincount(agent[dis > 0], minlength=k)
    c11 = np.bincount(agent[dis == 1], minlength=k)
    c1m = np.bincount(agent[dis >= 2], minlength=k)
    outv = np.bincount(agent[dis > agree], minlength=k)
    tied = np.bincount(agent[(dis > 0) & (dis == agree)], minlength=k)
    # free entries sorted by cell (a merge of K sorted runs: cheap for a stable sort)
    order = np.argsort(cell, kind="stable")
    fe = order[~is_o[order]]
    f_agent = agent[fe]
    f_start = np.concatenate([[0], np.cumsum(n_f)])
    m = _pair_table(agent[is_o], cell[is_o], f_agent, f_start, n_f, k)
    against = m + m.T  # K×K, symmetric: cells where i and j disagree
    ids = [v.station_id for v in views]
    # check 2.1: each agent's own footprint cells (labelled occupied by it) that others see free
    lin = cr * spec.width + cc  # sorted
    ego_a = np.repeat(np.arange(k), [len(v.ego_rows) for v in views])
    ego_lin = np.concatenate([v.ego_rows for v in views]).astype(np.int64) * spec.width + np.concatenate(
        [v.ego_cols for v in views]
    )
    pos = np.searchsorted(lin, ego_lin)
    valid = pos < n_c
    ego_a, pos = ego_a[valid], pos[valid]
    hit = lin[pos] == ego_lin[valid]
    ego_a, pos = ego_a[hit], pos[hit]
    if len(pos):  # an ego cell listed twice (overlapping boxes) counts once
        uniq = np.unique(ego_a * n_c + pos)
        ego_a, pos = uniq // n_c, uniq % n_c
    keys = agent * n_c + cell  # sorted: agent-major, cells ascending within an agent
    kpos = np.searchsorted(keys, ego_a * n_c + pos)
    kpos = np.minimum(kpos, len(keys) - 1)
    keep = (keys[kpos] == ego_a * n_c + pos) & is_o[kpos] & (n_f[pos] > 0)
    ego_a, pos = ego_a[keep], pos[keep]
    c21 = np.bincount(ego_a, minlength=k)
    c21_11 = np.bincount(ego_a[n_f[pos] == 1], minlength=k)
    c21_1m = np.bincount(ego_a[n_f[pos] >= 2], minlength=k)
    against21 = _pair_table(ego_a, pos, f_agent, f_start, n_f, k)
    for i, rep in enumerate(reports):
        rep.check22_cells = int(c22[i])
        rep.check22_one_vs_one = int(c11[i])
        rep.check22_one_vs_more = int(c1m[i])
        rep.outvoted_cells = int(outv[i])
        rep.tied_cells = int(tied[i])
        rep.check21_cells = int(c21[i])
        rep.check21_one_vs_one = int(c21_11[i])
        rep.check21_one_vs_more = int(c21_1m[i])
    for table, attr in ((against, "check22_against"), (against21, "check21_against")):
        ii, jj = np.nonzero(table)
        vals = table[ii, jj]
        for i, j, val in zip(ii.tolist(), jj.tolist(), vals.tolist()):
            getattr(reports[i], attr)[ids[j]] = val
    return reports
