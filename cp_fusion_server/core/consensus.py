"""Optional stage in step 2: one consistent box per vehicle seen by several agents.

Each agent places the vehicles it perceives through its own estimated pose, so every agent's
copy of the same car carries that agent's residual localization error, and the copies of
several agents land apart: each copy is an occupied claim, and the misplaced rims survive the
fusion (one occupied label outweighs two free ones). The errors of different agents are
independent, so their inverse-variance weighted mean is a better estimate than any copy.

The stage groups the placed boxes of *different* agents that are mutual nearest neighbours
within ``gate_m`` (for agents a, b: a's box i and b's box j when j is b's box nearest i and i
is a's box nearest j), takes connected groups (an agent's own estimated centre is a member
too, ``with_self``: the others' boxes of a connected vehicle join its own estimate), and moves
every box of a group to the group's weighted centre (weight 1 / (σ_owner² + σ_obj²), σ_owner
the owner's filter 1σ; an agent's own centre 1 / σ²). A group holding two boxes of one agent
(a chain through neighbours) is left as it was. Headings and sizes stay each agent's own.
Whole-array numpy: near pairs from a hash of gate-sized cells, the nearest box per (box,
agent) by one sort, label propagation over the links for the groups.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = ["ConsensusConfig", "consensus_positions"]

MIN_STD_M = 0.05


class ConsensusConfig(BaseModel):
    """Settings of the cross-agent box consensus (``FusionConfig.object_consensus``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    gate_m: float = Field(2.0, gt=0, le=10.0, description="max distance between two agents' boxes of one vehicle")
    object_std_m: float = Field(0.2, ge=0, description="std of a perceived object's position relative to its observer")
    with_self: bool = Field(True, description="an agent's own estimated centre joins the others' boxes of it")
    move_agents: bool = Field(
        False, description="an agent joined by the others' boxes of it moves to their centre first (with_self)"
    )


def pairs_within(px: np.ndarray, py: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i, j, distance) of every ordered pair i != j of points at most ``gate`` apart (any owner).

    Cells of side ``gate`` hash the points; only the 3×3 neighbouring cells are compared, so
    the cost follows the number of near pairs, not N² (thousands of boxes in a dense scene)."""
    n = len(px)
    cx = np.floor(px / gate).astype(np.int64)
    cy = np.floor(py / gate).astype(np.int64)
    span = int(cy.max() - cy.min()) + 3
    key = (cx - cx.min() + 1) * span + (cy - cy.min() + 1)
    order = np.argsort(key, kind="stable")
    skey = key[order]
    ii, jj = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            want = key + dx * span + dy
            lo = np.searchsorted(skey, want, side="left")
            hi = np.searchsorted(skey, want, side="right")
            cnt = hi - lo
            i = np.repeat(np.arange(n), cnt)
            start = np.repeat(lo - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt)
            jj.append(order[start + np.arange(len(i))])
            ii.append(i)
    i, j = np.concatenate(ii), np.concatenate(jj)
    d = np.hypot(px[i] - px[j], py[i] - py[j])
    keep = (i != j) & (d <= gate)
    return i[keep], j[keep], d[keep]


def mutual_links(px: np.ndarray, py: np.ndarray, owner: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """Edges (i, j), i < j: different owners, within the gate, each the other's nearest of its owner.

    The nearest point of owner o to i, if it lies within the gate, is among i's near pairs, so
    looking only at those gives the links of the all-pairs definition exactly (ties: the lower
    index, as ``argmin`` over an owner's points in index order). The pairs are grouped by one
    sort of the key (i, owner of j), each group's nearest found by two segment minima (distance,
    then index), and mutuality read from a table of every (point, owner)'s nearest: ~10x faster
    than a four-key lexsort and ``np.isin`` on the 300 000 pairs of a dense scene, same edges
    (``bench_kernels_prev.mutual_links_lexsort`` is that way, tests/test_core_kernels.py)."""
    i, j, d = pairs_within(px, py, gate)
    diff = owner[i] != owner[j]
    i, j, d = i[diff], j[diff], d[diff]
    n, k = len(px), int(owner.max()) + 1 if len(owner) else 1
    if len(i) == 0:
        return i, j
    gkey = i * k + owner[j]
    order = np.argsort(gkey, kind="stable")
    gkey, i, j, d = gkey[order], i[order], j[order], d[order]
    start = np.flatnonzero(np.concatenate([[True], gkey[1:] != gkey[:-1]]))
    seg = np.repeat(np.arange(len(start)), np.diff(np.append(start, len(gkey))))
    nearest_d = np.minimum.reduceat(d, start)
    j_at_min = np.where(d == nearest_d[seg], j, n)
    nj = np.minimum.reduceat(j_at_min, start)  # owner(nj)'s point nearest ni (lowest index on ties)
    ni, gk = i[start], gkey[start]
    back = nj * k + owner[ni]  # the key of nj's nearest among ni's owner
    if n * k <= DENSE_TABLE_ENTRIES:
        table = np.full(n * k, -1, dtype=np.int32 if n < 2**31 else np.int64)
        table[gk] = nj
        mutual = table[back] == ni
    else:  # gk is sorted: a binary search finds nj's entry for ni's owner
        at = np.minimum(np.searchsorted(gk, back), len(gk) - 1)
        mutual = (gk[at] == back) & (nj[at] == ni)
    keep = mutual & (ni < nj)
    return ni[keep], nj[keep]


DENSE_TABLE_ENTRIES = 1 << 22
"""Points × agents up to which ``mutual_links`` reads mutuality from a dense table (16 MB at
the limit); above it, a binary search over the sorted keys (the same answer)."""


def _groups(edges: tuple[np.ndarray, np.ndarray], n: int) -> np.ndarray:
    """Connected-component label of each of ``n`` points (the smallest index in its component)."""
    a, b = edges
    lab = np.arange(n)
    while True:
        nxt = lab.copy()
        np.minimum.at(nxt, a, lab[b])
        np.minimum.at(nxt, b, lab[a])
        nxt = nxt[nxt]  # pointer jumping
        if np.array_equal(nxt, lab):
            return lab
        lab = nxt


def _group_centres(
    px: np.ndarray, py: np.ndarray, po: np.ndarray, w: np.ndarray, gate: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(label, ok, cx, cy, sw) of the mutual-nearest groups of the points."""
    n_pts = len(px)
    lab = _groups(mutual_links(px, py, po, gate), n_pts)
    size = np.bincount(lab, minlength=n_pts)
    pairs = np.unique(np.stack([lab, po]), axis=1)
    distinct = np.bincount(pairs[0], minlength=n_pts)  # distinct owners per group
    ok = (size >= 2) & (size == distinct)  # ≥ 2 members, never two of one agent
    sw = np.bincount(lab, weights=w, minlength=n_pts)
    cx = np.bincount(lab, weights=w * px, minlength=n_pts) / np.maximum(sw, 1e-300)
    cy = np.bincount(lab, weights=w * py, minlength=n_pts) / np.maximum(sw, 1e-300)
    return lab, ok, cx, cy, sw


def consensus_positions(
    objects: np.ndarray,
    owner: np.ndarray,
    self_xy: np.ndarray,
    sigmas_m: np.ndarray | list[float],
    cfg: ConsensusConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(objects, self_xy, sigmas) after the consensus (copies).

    ``objects`` (n, 8): each group's x, y replaced by its weighted centre; ``owner``: (n,)
    index of each object's agent; ``self_xy``: (K, 2) the agents' estimated centres;
    ``sigmas_m``: (K,) their filters' position 1σ. With ``move_agents`` an agent whose centre
    is in a group first moves (its centre and all its boxes) to the group's centre, its σ to
    the group's, and the boxes are grouped again."""
    out = np.array(objects, dtype=np.float64).reshape(-1, 8)
    sxy = np.array(self_xy, dtype=np.float64).reshape(-1, 2)
    k = len(sxy)
    s2 = np.maximum(np.asarray(sigmas_m, dtype=np.float64), MIN_STD_M) ** 2
    if len(out) == 0 or k < 2:
        return out, sxy, np.sqrt(s2)
    own = np.asarray(owner, dtype=np.int64)
    n = len(out)
    for last in (not cfg.move_agents, True):
        w = 1.0 / (s2[own] + cfg.object_std_m**2)
        px, py, po = out[:, 0], out[:, 1], own
        if cfg.with_self:
            px, py = np.concatenate([px, sxy[:, 0]]), np.concatenate([py, sxy[:, 1]])
            po, w = np.concatenate([po, np.arange(k)]), np.concatenate([w, 1.0 / s2])
        lab, ok, cx, cy, sw = _group_centres(px, py, po, w, cfg.gate_m)
        if last:
            g = lab[:n]
            move = ok[g]
            out[move, 0] = cx[g[move]]
            out[move, 1] = cy[g[move]]
            return out, sxy, np.sqrt(s2)
        gs = lab[n:]
        fix = ok[gs]
        d = np.where(fix[:, None], np.stack([cx[gs], cy[gs]], axis=1) - sxy, 0.0)
        sxy = sxy + d
        out[:, :2] += d[own]
        s2 = np.where(fix, np.minimum(s2, 1.0 / sw[gs]), s2)
    raise AssertionError("unreachable")
