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

from . import parallel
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
    screen_flags: list[str] = field(default_factory=list)  # misbehaviour screening's causes this step
    excluded: bool = False  # screening removed this agent's evidence from the fused grid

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
        if self.screen_flags or self.excluded:
            lines.append(
                f"  screening: {', '.join(self.screen_flags) or 'no flag this step'}"
                + ("; EXCLUDED: its evidence is removed from the grid" if self.excluded else "")
            )
        if self.trust_weight < 1.0:
            lines.append(f"  trust weight {self.trust_weight:.3f}")
        return "\n".join(lines)


def _fmt_against(d: dict[int, int]) -> str:
    return ", ".join(f"agent {k}: {v} cells" for k, v in sorted(d.items(), key=lambda kv: (-kv[1], kv[0]))) or "-"


CO_BLOCK_BYTES = 32 * 1024 * 1024
"""Memory bound of one block of the co-occurrence product (two float32 agents x cells blocks)."""


def cooccurrence(
    b_agent: np.ndarray,
    b_cell: np.ndarray,
    k: int,
    n_cells: int,
    *a_lists: tuple[np.ndarray, np.ndarray],
    a_keys: list[np.ndarray] | None = None,
) -> list[np.ndarray]:
    """For each (a_agent, a_cell) list: the K×K counts [i, j] = number of cells c with an entry
    (i, c) in that list and an entry (j, c) in the b list (each list holds a pair at most once).

    A matrix product of agent × cell indicator matrices: BLAS does the K·K·cells
    multiply-adds (vectorised, on every core), where expanding the pairs cell by cell cost
    one numpy element per disagreeing pair, which grows with the square of the agents per
    cell in a dense scene. Exact: float32 sums of 0/1 are exact below 2^24 cells. Done in
    blocks of cells so memory stays under ``CO_BLOCK_BYTES``. ``a_keys``: each a list's
    ``agent · n_cells + cell``, when the caller has them (one block: they are its indices)."""
    outs = [np.zeros((k, k), dtype=np.float64) for _ in a_lists]
    if k == 0 or len(b_agent) == 0:
        return [o.astype(np.int64) for o in outs]
    block = max(1024, CO_BLOCK_BYTES // (8 * k))

    def indicator(ag: np.ndarray, ce: np.ndarray, c0: int, w: int, keys: np.ndarray | None = None) -> np.ndarray:
        m = np.zeros((k, w), dtype=np.float32)
        if n_cells <= block:  # one block: c0 = 0, w = n_cells
            m.reshape(-1)[ag * w + ce if keys is None else keys] = 1.0
            return m
        sel = (ce >= c0) & (ce < c0 + w)
        m.reshape(-1)[ag[sel] * w + (ce[sel] - c0)] = 1.0
        return m

    for c0 in range(0, n_cells, block):
        w = min(block, n_cells - c0)
        b_t = indicator(b_agent, b_cell, c0, w).T
        for i, (out, (ag, ce)) in enumerate(zip(outs, a_lists)):
            if len(ag):
                out += indicator(ag, ce, c0, w, None if a_keys is None else a_keys[i]) @ b_t
    return [np.rint(o).astype(np.int64) for o in outs]


DENSE_PRODUCT_RATIO = 200.0
"""Use the matrix product when its multiply-adds (K·K·cells) are fewer than this many times the
disagreeing pairs: BLAS does ~200 multiply-adds in the time numpy expands one pair (measured
on the dense case of ``cp-bench fusion``)."""


def disagreement_tables(
    f_agent: np.ndarray,
    f_cell: np.ndarray,
    n_f: np.ndarray,
    k: int,
    n_cells: int,
    *a_lists: tuple[np.ndarray, np.ndarray],
    pairs: int | None = None,
    a_keys: list[np.ndarray] | None = None,
) -> list[np.ndarray]:
    """For each (a_agent, a_cell) list, the K×K counts of cells where agent i has an entry in
    the list and agent j labels the cell free. Two exact ways, the cheaper one chosen: the
    matrix product (few agents, many shared cells: the dense case) or the expansion of every
    pair (many agents that mostly do not overlap: a large map). ``pairs`` (the number of
    pairs, counted here when not given) only chooses the way: both give the same tables;
    ``a_keys`` (each list's agent · n_cells + cell) spares the product recomputing them."""
    if pairs is None:
        pairs = sum(int(n_f[c].sum()) for _a, c in a_lists)
    if k * k * n_cells <= DENSE_PRODUCT_RATIO * pairs:
        return cooccurrence(f_agent, f_cell, k, n_cells, *a_lists, a_keys=a_keys)
    f_start = np.concatenate([[0], np.cumsum(n_f)])
    f_sorted = agents_by_cell(f_agent, f_cell, k)
    return [pairwise_table(a, c, f_sorted, f_start, n_f, k) for a, c in a_lists]


def agents_by_cell(agent: np.ndarray, cell: np.ndarray, k: int) -> np.ndarray:
    """The entries' agents ordered by cell (by agent within a cell): one sort of the keys
    cell·K + agent (numpy's vectorised sort), ~3x faster than a stable argsort by cell and a
    gather. The order within a cell does not change a pair table."""
    keys: np.ndarray = np.sort(cell * k + agent) % k
    return keys


def pairwise_table(
    a_agent: np.ndarray, a_cell: np.ndarray, f_sorted: np.ndarray, f_start: np.ndarray, n_f: np.ndarray, k: int
) -> np.ndarray:
    """K×K counts by expanding every (entry, agent labelling its cell free) pair as flat arrays
    (a join on the cell; ``f_sorted``: the free entries' agents sorted by cell, ``f_start``:
    where each cell's run begins). Cost: the number of pairs."""
    reps = n_f[a_cell]
    total = int(reps.sum())
    if total == 0:
        return np.zeros((k, k), dtype=np.int64)
    first = np.repeat(f_start[a_cell], reps)
    j = f_sorted[first + np.arange(total) - np.repeat(np.cumsum(reps) - reps, reps)]
    i = np.repeat(a_agent, reps)
    return np.bincount(i * k + j, minlength=k * k).reshape(k, k)


def _agent_entries(v: AgentView, cr: np.ndarray, cc: np.ndarray, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """(conflict-cell index, label) of the conflict cells ``a:b`` (the rows of ``v``'s window)
    that agent ``v`` sees."""
    if b <= a:
        return np.zeros(0, np.int64), np.zeros(0, np.uint8)
    w = v.labels.shape[1]
    lc = cc[a:b] - v.c0
    idx = np.flatnonzero(np.less(lc.view(np.uint64), w))  # 0 <= lc < w in one compare
    lv = v.labels.reshape(-1)[(cr[a:b][idx] - v.r0) * w + lc[idx]]
    seen = lv.nonzero()[0]
    return idx[seen] + a, lv[seen]


ConflictEntries = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _runs(views: list[AgentView], cr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each agent's window as a contiguous run ``[a, b)`` of the row-sorted conflict cells."""
    heights = np.array([v.labels.shape[0] for v in views], dtype=np.int64)
    r0s = np.array([v.r0 for v in views], dtype=np.int64)
    return np.searchsorted(cr, r0s), np.searchsorted(cr, r0s + heights)


def conflict_entries(views: list[AgentView], counts: LabelCounts) -> ConflictEntries | None:
    """The conflict cells (row-major sorted ``cr, cc``: labelled occupied by some agent and
    free by another) and the sparse entries ``(cell index, agent index, is_occupied)`` of
    every agent that labels one of them, agent-major; None when there are none."""
    k = len(views)
    if k < 2 or counts.n_occ.size == 0:
        return None
    cr, cc = counts.conflict_cells()
    if len(cr) == 0:
        return None
    run_a, run_b = _runs(views, cr)
    entries = parallel.map_ordered(lambda i: _agent_entries(views[i], cr, cc, int(run_a[i]), int(run_b[i])), range(k))
    cell = np.concatenate([e[0] for e in entries])
    agent = np.repeat(np.arange(k), [len(e[0]) for e in entries])
    is_o = np.concatenate([e[1] for e in entries]) == VISIBLE_OCCUPIED
    return cr, cc, cell, agent, is_o


@dataclass
class _Conflicts:
    """The conflict cells (row-major sorted, with their label counts) and what each entry's
    vote class is: ``klass[cell + n_c * is_occupied]`` (see ``assess``)."""

    cr: np.ndarray
    cc: np.ndarray
    lin: np.ndarray  # cr * width + cc, sorted
    n_o: np.ndarray
    n_f: np.ndarray
    klass: np.ndarray  # (2 n_c,) uint8


def _conflicts(spec: GridSpec, counts: LabelCounts) -> _Conflicts:
    cr, cc = counts.conflict_cells()
    w = counts.n_occ.shape[1]
    at = (cr - counts.r0) * w + (cc - counts.c0)
    n_o = counts.n_occ.reshape(-1)[at].astype(np.int64)
    n_f = counts.n_free.reshape(-1)[at].astype(np.int64)
    # an entry's class = (others disagreeing: 0 / 1 / more) x (vote: lost / tied / won); a free
    # label has n_o disagreeing and n_f agreeing (itself included), an occupied one the reverse
    dis = np.concatenate([n_o, n_f])
    agree = np.concatenate([n_f, n_o])
    klass = (np.minimum(dis, 2) * 3 + np.sign(agree - dis) + 1).astype(np.uint8)
    return _Conflicts(cr, cc, cr * spec.width + cc, n_o, n_f, klass)


@dataclass
class _AgentVotes:
    occ: np.ndarray  # conflict-cell indices the agent labels occupied
    free: np.ndarray  # ... labels free
    classes: np.ndarray  # (9,) entries per vote class


def _agent_votes(v: AgentView, cf: _Conflicts, a: int, b: int) -> _AgentVotes:
    """One agent's entries on the conflict cells and its vote classes."""
    idx, lv = _agent_entries(v, cf.cr, cf.cc, a, b)
    is_o = lv == VISIBLE_OCCUPIED
    classes = np.bincount(cf.klass[idx + len(cf.cr) * is_o], minlength=9)
    return _AgentVotes(idx[is_o], idx[~is_o], classes)


def _contested_ego(
    views: list[AgentView], cf: _Conflicts, o_agent: np.ndarray, keys: np.ndarray, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """Check 2.1's entries, all agents at once: (agent, conflict-cell index) of each agent's own
    footprint cells that are conflict cells it labels occupied (among its occupied entries,
    ``keys`` = agent · n_c + cell, ascending), each once."""
    n_c, k = len(cf.cr), len(views)
    ego_a = np.repeat(np.arange(k), [len(v.ego_rows) for v in views])
    if len(ego_a) == 0 or len(o_agent) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    ego_lin = np.concatenate([v.ego_rows for v in views]).astype(np.int64) * width + np.concatenate(
        [v.ego_cols for v in views]
    )
    pos = np.minimum(np.searchsorted(cf.lin, ego_lin), n_c - 1)
    hit = cf.lin[pos] == ego_lin
    q = ego_a[hit] * n_c + pos[hit]
    at = np.minimum(np.searchsorted(keys, q), len(keys) - 1)
    uniq = sorted_unique(q[keys[at] == q])  # an ego cell listed twice (overlapping boxes) counts once
    return uniq // n_c, uniq % n_c


def sorted_unique(a: np.ndarray) -> np.ndarray:
    """``np.unique`` of a 1-D integer array (sorted distinct values, same dtype) by one sort and
    a neighbour compare: numpy 2's ``np.unique`` hashes first and sorts after, ~20x slower on
    the 20 000 contested ego cells of the dense case."""
    s = np.sort(a)
    return s[np.concatenate([[True], s[1:] != s[:-1]])] if len(s) else s


def assess(
    spec: GridSpec,
    views: list[AgentView],
    pos_sigmas: list[float],
    counts: LabelCounts,
    cov_threshold: float,
) -> list[ReliabilityReport]:
    """Run checks (a)–(d) for all agents; returns one report per view, in the views' order.

    Per agent (on threads): its labels at the conflict cells in its window, each entry's vote
    class by one look-up (the per-cell label counts come from ``counts``), its contested ego
    cells; then the agent-vs-agent tables over the occupied / free entries."""
    reports = _self_contradiction_reports(views, pos_sigmas, cov_threshold)
    k = len(views)
    if k < 2 or counts.n_occ.size == 0:
        return reports
    cf = _conflicts(spec, counts)
    n_c = len(cf.cr)
    if n_c == 0:
        return reports
    run_a, run_b = _runs(views, cf.cr)
    votes = parallel.map_ordered(lambda i: _agent_votes(views[i], cf, int(run_a[i]), int(run_b[i])), range(k))
    per = np.stack([vt.classes for vt in votes]).reshape(k, 3, 3)  # [agent, dis, vote]
    c11, c1m = per[:, 1].sum(axis=1), per[:, 2].sum(axis=1)
    o_agent, o_cell = _stacked([vt.occ for vt in votes])
    f_agent, f_cell = _stacked([vt.free for vt in votes])
    o_keys = o_agent * n_c + o_cell  # ascending (agent-major, cells ascending in each)
    ego_a, pos = _contested_ego(views, cf, o_agent, o_keys, spec.width)
    # the occupied entries on a cell are the agents labelling it occupied (its count): the pairs
    # are counted per cell, not per entry
    (m,) = disagreement_tables(
        f_agent, f_cell, cf.n_f, k, n_c, (o_agent, o_cell), pairs=int(cf.n_o @ cf.n_f), a_keys=[o_keys]
    )
    against21 = _ego_table(f_agent, f_cell, ego_a, pos, k, n_c)
    for i, rep in enumerate(reports):
        rep.check22_cells = int(c11[i] + c1m[i])
        rep.check22_one_vs_one = int(c11[i])
        rep.check22_one_vs_more = int(c1m[i])
        rep.outvoted_cells = int(per[i, :, 0].sum())
        rep.tied_cells = int(per[i, 1:, 1].sum())
    c21 = np.bincount(ego_a, minlength=k)
    c21_11 = np.bincount(ego_a[cf.n_f[pos] == 1], minlength=k)
    c21_1m = np.bincount(ego_a[cf.n_f[pos] >= 2], minlength=k)
    for i, rep in enumerate(reports):
        rep.check21_cells = int(c21[i])
        rep.check21_one_vs_one = int(c21_11[i])
        rep.check21_one_vs_more = int(c21_1m[i])
    ids = np.array([v.station_id for v in views])
    for table, attr in ((m + m.T, "check22_against"), (against21, "check21_against")):  # m + m.T: symmetric
        for i in np.flatnonzero(table.any(axis=1)).tolist():
            jj = np.flatnonzero(table[i])
            getattr(reports[i], attr).update(zip(ids[jj].tolist(), table[i, jj].tolist()))
    return reports


def _stacked(parts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(agent index, value) of per-agent arrays, agent-major."""
    return np.repeat(np.arange(len(parts)), [len(p) for p in parts]), np.concatenate(parts)


def _ego_table(
    f_agent: np.ndarray, f_cell: np.ndarray, ego_a: np.ndarray, pos: np.ndarray, k: int, n_c: int
) -> np.ndarray:
    """Check 2.1's K×K table: contested ego cells of agent i that agent j labels free. Few
    cells: the pairs are expanded over the free entries on those cells only."""
    if len(pos) == 0:
        return np.zeros((k, k), dtype=np.int64)
    mark = np.zeros(n_c, dtype=bool)
    mark[pos] = True
    sel = np.flatnonzero(mark[f_cell])
    n_f = np.bincount(f_cell[sel], minlength=n_c)
    f_sorted = agents_by_cell(f_agent[sel], f_cell[sel], k)
    return pairwise_table(ego_a, pos, f_sorted, np.concatenate([[0], np.cumsum(n_f)]), n_f, k)


def _self_contradiction_reports(
    views: list[AgentView], pos_sigmas: list[float], cov_threshold: float
) -> list[ReliabilityReport]:
    """One report per agent with check (a), for all agents at once: objects with cells, none
    of them covered by the agent's own sensors."""
    k = len(views)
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
    return reports
