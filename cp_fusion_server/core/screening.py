"""Misbehaviour screening: whose evidence is removed from the fused grid (trust, second design).

Trust weighting (``extensions.trust_weight``) softened every agent by its conflict count, and
conflicts are symmetric: a liar and the honest agents it contradicts lose trust alike, and with
no attack at all localization noise drags every agent down. Screening instead decides, per
agent and step, whether its claims are physically consistent with the *other* agents', and
removes a detected liar's labels from the counts and the fusion (not softened).

Each agent i is *flagged*, against the agents currently kept, for:

* ``stamp``: its stamp is ahead of fusion time by more than ``stamp_lead_ms`` (a clock set
  forward; a future stamp beyond the server's admission window never gets this far);
* ``self_contradiction``: check (a) found an object none of whose cells its own sensors cover
  (a false position far from what it sees);
* ``jump``, ``appear``, ``vanish`` (``continuity``): its own stream broke physics (its position
  jumped; an object appeared out of, or vanished into, space its own sensors saw free). These
  need no witness; they hold the station out until other agents vouch for what broke;
* ``position``: at least ``position_fraction`` of its own footprint (and ``min_cells`` cells)
  is *free-only* for the others: some see it free, none occupied. It says it is where the
  others see nothing (a false position, a replayed view, an invented station);
* ``phantom``: its occupied claims besides its own footprint that are free-only for the others
  form a blob: at least ``blob_cells`` cells survive a 3x3 erosion (an object, not the sliver
  localization noise leaves on a box outline);
* ``denial``: the same for its free claims where others see occupied and none free (an erased
  object, free space cast from a false origin).

``phantom`` and ``denial`` count a contradicted cell only if the agent's previous CPM had a
contradiction of the same kind, itself a blob, within ``persist_m`` of it (per axis): an honest
sensor misses an object now and then, independently from CPM to CPM (p_detect 0.95 in the
simulated sensors), and a view with many objects seen by others has such a miss in most CPMs,
while a ghost or an erased car is claimed in every one. A CPM fused again (no newer one yet) is
compared with the CPM before it, never with itself.

Liars contradict honest agents too (an erasing agent sees an honest car's footprint free), so
the decision is greedy: the flagged kept agents with the highest score (contradicted cells x
witnesses, times 1 + the agent's earlier suspicion; ``stamp``, ``self_contradiction`` and the
continuity breaks first)
are set aside and the others' flags recomputed without them, until no kept agent is flagged.
A one-to-one dispute (every contradicted cell has a single witness) goes against the side with
the strictly higher earlier suspicion; with none higher both sides are set aside, unresolved:
one witness against one claimant decides nothing. The final flags are those against
the final kept set; cost: window-sized array passes per agent and pass, no per-cell loop.

Per station a suspicion s persists between steps (like the particle filters, reproducible
from the log): s <- decay*s + [flagged]. An agent is excluded once s >= exclude_at (with the
defaults: flagged in three consecutive steps, or in four of five) while s stays there, or while
a continuity hold lasts (its flags then end with ``held``), and an
agent excluded in the last step witnesses against no one in this one. Its
trust is 0 while excluded; otherwise 1 while s <= 1 (a single flagged step: honest agents
have them, e.g. a detection it missed that two others made), falling toward 1/2 as s nears
exclude_at. Ordering weights: position cells count ``position_weight``, denial cells
``denial_weight`` (honest sensors miss objects; they do not invent their own position).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cp_schemas.geometry.grid import GridSpec

from .bayes import LabelCounts
from .continuity import CONTINUITY_CAUSES, Continuity, ContinuityParams
from .fov import VISIBLE_FREE, VISIBLE_OCCUPIED, AgentView
from .inputs import AgentInput
from .reliability import ReliabilityReport

__all__ = ["ScreeningConfig", "Screener", "Screening", "CAUSES"]

CAUSES = ("stamp", "self_contradiction", *CONTINUITY_CAUSES, "position", "phantom", "denial", "held")
_KERNEL = np.ones((3, 3), dtype=np.uint8)
_SELF_EVIDENT = 1e9  # score of stamp / self-contradiction / continuity flags: set aside before any other


class ScreeningConfig(BaseModel):
    """Settings of misbehaviour screening (``FusionConfig.screening``; None: off)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    stamp_lead_ms: float = Field(150.0, ge=0.0, description="a stamp further ahead of fusion time is a lie")
    position_fraction: float = Field(0.5, gt=0.0, le=1.0, description="share of the footprint free-only for others")
    min_cells: int = Field(4, ge=1, description="position: at least this many free-only footprint cells")
    blob_cells: int = Field(3, ge=1, description="phantom / denial: cells left after a 3x3 erosion")
    position_weight: float = Field(
        2.0,
        ge=1.0,
        le=10.0,
        description="position cells count this much in the ordering (a false presence is the root lie)",
    )
    denial_weight: float = Field(
        0.5, gt=0.0, le=1.0, description="denial cells count this much in the ordering (honest sensors miss objects)"
    )
    min_witnesses: int = Field(1, ge=1, description="other agents that must contradict a cell for it to count")
    persist_m: float = Field(
        2.0,
        ge=0.0,
        description="phantom / denial: a contradicted cell counts only if the agent's previous CPM contradicted "
        "one within this distance (per axis) too (an honest sensor's misses are independent from step to step, a lie "
        "lasts; 0: off)",
    )
    self_contradiction: bool = Field(True, description="check (a) flags (objects its own sensors cannot cover)")
    decay: float = Field(0.7, ge=0.0, lt=1.0, description="suspicion carried to the next step")
    exclude_at: float = Field(2.0, gt=0.0, description="suspicion at which the agent's evidence is removed")
    max_passes: int = Field(64, ge=1, description="greedy passes per step (each sets aside >= 1 agent)")
    jump_m: float = Field(2.0, ge=0.0, description="continuity: a dead-reckoned jump of its own position (0: off)")
    track_steps: int = Field(
        5, ge=2, le=50, description="continuity: reports on each side of a jump / before an object"
    )
    confirm_steps: int = Field(
        4, ge=1, le=50, description="continuity: reports an appeared / vanished object must last"
    )
    match_m: float = Field(2.5, gt=0.0, description="continuity: one object in two reports, dead-reckoned, within this")
    free_cells: int = Field(1, ge=0, le=5, description="continuity: half-width of the block that must be seen free")
    object_continuity: bool = Field(True, description="continuity: the appear / vanish checks")
    hold: bool = Field(True, description="a continuity break holds the station out until another agent vouches for it")
    vouch_m: float = Field(1.5, gt=0.0, description="hold: another agent's box this close to a claim vouches for it")
    hold_max_s: float = Field(0.0, ge=0.0, description="a hold ends after this long even if no one vouched (0: never)")


@dataclass
class Screening:
    """One step's verdicts, in the views' order."""

    flags: list[list[str]]
    excluded: list[bool]
    trust: list[float]
    suspicion: list[float]

    @property
    def kept(self) -> list[int]:
        return [i for i, e in enumerate(self.excluded) if not e]


@dataclass
class _Local:
    """One agent's labels as int16 planes in its slice of the counts window."""

    sl: tuple[slice, slice]
    occ: np.ndarray
    free: np.ndarray
    ego: np.ndarray  # bool, own footprint cells inside the window
    n_ego: int


def _locals(views: list[AgentView], counts: LabelCounts) -> list[_Local]:
    out = []
    for v in views:
        h, w = v.labels.shape
        if h == 0 or w == 0:  # a sensor window off the grid: no labels, and r0/c0 may lie off it
            z = np.zeros((0, 0), dtype=np.int16)
            out.append(_Local((slice(0, 0), slice(0, 0)), z, z, z.astype(bool), 0))
            continue
        sl = (slice(v.r0 - counts.r0, v.r0 - counts.r0 + h), slice(v.c0 - counts.c0, v.c0 - counts.c0 + w))
        ego = np.zeros((h, w), dtype=bool)
        er, ec = v.ego_rows.astype(np.int64) - v.r0, v.ego_cols.astype(np.int64) - v.c0
        ok = (er >= 0) & (er < h) & (ec >= 0) & (ec < w)
        ego[er[ok], ec[ok]] = True
        occ = (v.labels == VISIBLE_OCCUPIED).astype(np.int16)
        free = (v.labels == VISIBLE_FREE).astype(np.int16)
        out.append(_Local(sl, occ, free, ego, int(np.count_nonzero(ego))))
    return out


def _blob(mask: np.ndarray) -> int:
    """Cells of ``mask`` whose 3x3 neighbourhood is all in ``mask``."""
    if not mask.any():
        return 0
    return int(np.count_nonzero(cv2.erode(mask.view(np.uint8), _KERNEL)))


@dataclass
class _Verdict:
    causes: list[str] = field(default_factory=list)
    score: float = 0.0
    single: bool = False  # every contradicted cell has exactly one witness (a one-to-one dispute)
    mask: np.ndarray | None = None  # the contradicted cells (its window), when single
    raw: dict[str, np.ndarray] = field(default_factory=dict)  # phantom / denial blobs before persistence


def _judge(
    cfg: ScreeningConfig,
    loc: _Local,
    occ_k: np.ndarray,
    free_k: np.ndarray,
    kept: bool,
    before: dict[str, np.ndarray] | None = None,
) -> _Verdict:
    """Flags of one agent against the kept agents' counts (itself left out); ``before``: per
    phantom / denial, the cells near those its previous step contradicted (None: persistence off)."""
    o = occ_k[loc.sl]
    f = free_k[loc.sl]
    if kept:
        o = o - loc.occ
        f = f - loc.free
    free_only = (f >= cfg.min_witnesses) & (o == 0)
    occ_only = (o >= cfg.min_witnesses) & (f == 0)
    out = _Verdict()
    hits: list[tuple[np.ndarray, np.ndarray, float]] = []
    if loc.n_ego:
        pos = free_only & loc.ego
        n_pos = int(np.count_nonzero(pos))
        if n_pos >= cfg.min_cells and n_pos >= cfg.position_fraction * loc.n_ego:
            out.causes.append("position")
            hits.append((pos, f, cfg.position_weight))
    for name, mask, witnesses, weight in (
        ("phantom", (loc.occ > 0) & ~loc.ego & free_only, f, 1.0),
        ("denial", (loc.free > 0) & occ_only, o, cfg.denial_weight),
    ):
        blob = _blob(mask) >= cfg.blob_cells
        if before is not None:
            if blob:  # a contradiction in its own right, not the slivers noise leaves
                out.raw[name] = mask
            mask = mask & before[name] if name in before else np.zeros_like(mask)
            blob = blob and _blob(mask) >= cfg.blob_cells
        if blob:
            out.causes.append(name)
            hits.append((mask, witnesses, weight))
    if hits:
        out.score = sum(wt * float(w[m].sum()) for m, w, wt in hits)  # contradicted cells x witnesses
        out.single = all(int(w[m].max()) == 1 for m, w, _ in hits)
        if out.single:
            out.mask = np.logical_or.reduce([m for m, _, _ in hits])
    return out


def _overlap(a: tuple[slice, slice], b: tuple[slice, slice]) -> tuple[tuple[slice, slice], tuple[slice, slice]] | None:
    """The common part of two windows, as slices local to each (None: disjoint)."""
    r0, r1 = max(a[0].start, b[0].start), min(a[0].stop, b[0].stop)
    c0, c1 = max(a[1].start, b[1].start), min(a[1].stop, b[1].stop)
    if r1 <= r0 or c1 <= c0:
        return None
    return (
        (slice(r0 - a[0].start, r1 - a[0].start), slice(c0 - a[1].start, c1 - a[1].start)),
        (slice(r0 - b[0].start, r1 - b[0].start), slice(c0 - b[1].start, c1 - b[1].start)),
    )


def _accusers(i: int, mask: np.ndarray, locs: list[_Local], kept: np.ndarray) -> list[int]:
    """The kept agents labelling one of ``mask``'s cells opposite to agent ``i``."""
    out = []
    for j in np.flatnonzero(kept).tolist():
        ov = _overlap(locs[i].sl, locs[j].sl) if j != i else None
        if ov is None:
            continue
        a, b = ov
        m = mask[a]
        li, lj = locs[i], locs[j]
        if np.any(m & (((li.occ[a] > 0) & (lj.free[b] > 0)) | ((li.free[a] > 0) & (lj.occ[b] > 0)))):
            out.append(j)
    return out


def _losers(
    top: list[int],
    evident: list[list[str]],
    verdicts: list[_Verdict],
    prev: list[float],
    locs: list[_Local],
    kept: np.ndarray,
) -> list[int]:
    """Whom a pass sets aside among the top-scored candidates. A one-to-one dispute (every
    contradicted cell has one witness) goes against the side with the strictly higher
    suspicion from earlier steps; with none higher, both sides are set aside, unresolved."""
    if any(evident[i] for i in top) or not all(verdicts[i].single for i in top):
        return top
    if len(top) > 1:
        worst = max(prev[i] for i in top)
        loser = [i for i in top if prev[i] == worst]
        return loser if len(loser) == 1 else top
    i = top[0]
    mask = verdicts[i].mask
    acc = _accusers(i, mask, locs, kept) if mask is not None else []
    if not acc or prev[i] > max(prev[j] for j in acc):
        return [i]
    return [i] + acc


class Screener:
    """Per-station suspicion between steps, and the per-step screening."""

    def __init__(self, cfg: ScreeningConfig, spec: GridSpec) -> None:
        self.cfg = cfg
        self._res = spec.resolution
        self.suspicion: dict[int, float] = {}
        self.excluded: set[int] = set()
        # per station: (row, col) of its window on the grid and its last phantom / denial cells
        self.contradicted: dict[int, _Contradicted] = {}
        self.continuity = Continuity(
            ContinuityParams(
                cfg.jump_m,
                cfg.track_steps,
                cfg.confirm_steps,
                cfg.match_m,
                cfg.free_cells,
                cfg.object_continuity,
                vouch_m=cfg.vouch_m,
                hold_max_s=cfg.hold_max_s,
            ),
            spec,
        )

    def forget(self, station_id: int) -> None:
        self.suspicion.pop(station_id, None)
        self.excluded.discard(station_id)
        self.contradicted.pop(station_id, None)
        self.continuity.forget(station_id)

    def screen(
        self,
        t_ns: int,
        agents: list[AgentInput],
        views: list[AgentView],
        counts: LabelCounts,
        self_contradicting: list[int],
    ) -> Screening:
        """Flag, set aside greedily, update suspicion: the step's verdicts (see module doc)."""
        cfg = self.cfg
        k = len(views)
        broken, held = self.continuity.check(t_ns, agents, views, [v.station_id not in self.excluded for v in views])
        held = [h and cfg.hold for h in held]
        evident = [
            (["stamp"] if a.t_ns - t_ns > cfg.stamp_lead_ms * 1e6 else [])
            + (["self_contradiction"] if cfg.self_contradiction and n > 0 else [])
            + b
            for a, n, b in zip(agents, self_contradicting, broken)
        ]
        prev = [self.suspicion.get(v.station_id, 0.0) for v in views]
        verdicts = [_Verdict() for _ in range(k)]
        # agents excluded after the last step witness against no one (their evidence is out)
        kept = np.array([v.station_id not in self.excluded for v in views], dtype=bool)
        if k and counts.n_occ.size:
            locs = _locals(views, counts)
            occ_k = counts.n_occ.astype(np.int16)
            free_k = counts.n_free.astype(np.int16)
            for j in np.flatnonzero(~kept).tolist():
                occ_k[locs[j].sl] -= locs[j].occ
                free_k[locs[j].sl] -= locs[j].free
            before = [self._before(v, a.t_ns, loc, counts) for v, a, loc in zip(views, agents, locs)]
            todo = list(range(k))
            for _ in range(cfg.max_passes):
                for i in todo:
                    verdicts[i] = _judge(cfg, locs[i], occ_k, free_k, bool(kept[i]), before[i])
                # an agent found lying before is the likelier culprit: scores grow with suspicion
                scores = [
                    _SELF_EVIDENT if evident[i] else verdicts[i].score * (1.0 + prev[i]) if verdicts[i].causes else -1.0
                    for i in range(k)
                ]
                cand = [i for i in range(k) if kept[i] and scores[i] >= 0]
                if not cand:
                    break
                best = max(scores[i] for i in cand)
                out = _losers([i for i in cand if scores[i] == best], evident, verdicts, prev, locs, kept)
                for j in out:
                    kept[j] = False
                    occ_k[locs[j].sl] -= locs[j].occ
                    free_k[locs[j].sl] -= locs[j].free
                todo = [i for i in range(k) if any(_meets(locs[i].sl, locs[j].sl) for j in out)]
            if cfg.persist_m > 0:
                for v, a, loc, vd in zip(views, agents, locs, verdicts):
                    rec = self.contradicted.get(v.station_id)
                    if rec is not None and rec.t_ns == a.t_ns:
                        continue  # the same CPM fused again (no newer one yet): one step, not two
                    cells = _cropped(counts.r0 + loc.sl[0].start, counts.c0 + loc.sl[1].start, vd.raw)
                    self.contradicted[v.station_id] = _Contradicted(a.t_ns, cells, rec.cells if rec else None)
        return self._update(views, [e + v.causes for e, v in zip(evident, verdicts)], held)

    def _before(self, v: AgentView, t_ns: int, loc: _Local, counts: LabelCounts) -> dict[str, np.ndarray] | None:
        """The cells within ``persist_m`` (per axis) of those the station's previous CPM
        contradicted, in its window now (None: persistence off). ``t_ns``: the stamp of the CPM
        fused now; fused again in a later step, a CPM is compared with the one before it, never
        with itself (live, a CPM is fused until a newer one comes)."""
        if self.cfg.persist_m <= 0:
            return None
        rec = self.contradicted.get(v.station_id)
        last = None if rec is None else rec.before if rec.t_ns == t_ns else rec.cells
        h, w = loc.occ.shape
        if last is None or h == 0 or w == 0:
            return {}
        r0, c0 = counts.r0 + loc.sl[0].start, counts.c0 + loc.sl[1].start
        n = int(np.ceil(self.cfg.persist_m / self._res))
        kernel = np.ones((2 * n + 1, 2 * n + 1), dtype=np.uint8)
        out = {}
        window = (slice(r0, r0 + h), slice(c0, c0 + w))
        for name, m in last[2].items():
            ov = _overlap(window, (slice(last[0], last[0] + m.shape[0]), slice(last[1], last[1] + m.shape[1])))
            if ov is None:
                continue
            # the stored cells inside the window, grown by n cells in a small array, cut to the window
            (wr, wc), part = ov[0], m[ov[1]]
            grown = cv2.dilate(np.pad(part.view(np.uint8), n), kernel) > 0
            gr0, gc0 = wr.start - n, wc.start - n
            here = np.zeros((h, w), dtype=bool)
            a, b = max(gr0, 0), min(gr0 + grown.shape[0], h)
            c, d = max(gc0, 0), min(gc0 + grown.shape[1], w)
            here[a:b, c:d] = grown[a - gr0 : b - gr0, c - gc0 : d - gc0]
            out[name] = here
        return out

    def apply(
        self,
        t_ns: int,
        agents: list[AgentInput],
        views: list[AgentView],
        counts: LabelCounts,
        reports: list[ReliabilityReport],
    ) -> list[int] | None:
        """The pipeline's call: screen, write verdicts and trust into the reports; the indices
        of the agents whose evidence is fused, or None when it is all of them."""
        sc = self.screen(t_ns, agents, views, counts, [len(r.self_contradicting_objects) for r in reports])
        for r, fl, ex, tr in zip(reports, sc.flags, sc.excluded, sc.trust):
            r.screen_flags, r.excluded, r.trust_weight = fl, ex, tr
        return sc.kept if any(sc.excluded) else None

    def _update(self, views: list[AgentView], flags: list[list[str]], held: list[bool]) -> Screening:
        cfg = self.cfg
        sus, excl, trust = [], [], []
        for v, fl, hd in zip(views, flags, held):
            s = cfg.decay * self.suspicion.get(v.station_id, 0.0) + (1.0 if fl else 0.0)
            self.suspicion[v.station_id] = s
            sus.append(s)
            out = s >= cfg.exclude_at or hd
            if hd:
                fl.append("held")  # reported; the suspicion above counted the flags before it
            (self.excluded.add if out else self.excluded.discard)(v.station_id)
            excl.append(out)
            # one flagged step (s <= 1: honest agents have them, e.g. a detection missed that two
            # others make) leaves trust at 1; repeated flags lower it toward 1/2; excluded: 0
            t = 1.0 - 0.5 * float(np.clip((s - 1.0) / max(cfg.exclude_at - 1.0, 1e-9), 0.0, 1.0))
            trust.append(0.0 if out else t)
        return Screening(flags, excl, trust, sus)


_Cells = tuple[int, int, dict[str, np.ndarray]]  # a window's grid cell (r0, c0), its masks by kind


@dataclass
class _Contradicted:
    """What a station's latest CPM (stamped ``t_ns``) contradicted, and the CPM's before it."""

    t_ns: int
    cells: _Cells
    before: _Cells | None


def _cropped(r0: int, c0: int, masks: dict[str, np.ndarray]) -> _Cells:
    """``masks`` (one window at grid cell ``r0``, ``c0``) cut to the bounding box of their cells."""
    on = [m for m in masks.values() if m.any()]
    if not on:
        return r0, c0, {}
    rows, cols = np.nonzero(np.logical_or.reduce(on))
    a, b, c, d = int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1
    return r0 + a, c0 + c, {n: m[a:b, c:d] for n, m in masks.items() if m.any()}


def _meets(a: tuple[slice, slice], b: tuple[slice, slice]) -> bool:
    return all(x.start < y.stop and y.start < x.stop for x, y in zip(a, b))
