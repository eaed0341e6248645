"""Continuity of each station's own stream: what no honest sensor and no real car can report.

Screening's other flags (``screening``) need a witness: another agent covering the cells a
liar lies about. These checks need none; they compare a station with its own recent reports
(kept per station, like the particle filters, so ``cp-log reproduce`` recomputes them):

* ``jump``: its reported positions, each dead-reckoned to now with its own reported velocities
  (trapezoid), moved by more than ``jump_m`` between the last ``track_steps`` reports and the
  ``track_steps`` before. White localization noise averages out over the two halves (sigma 0.5 m:
  the difference has sigma 0.32 m per axis); a car does not teleport (a false offset switched
  on, a replay of where it was seconds ago, a position pinned elsewhere);
* ``appear``: an object it reports in ``confirm_steps + 1`` reports in a row that it did not
  report in any of the ``track_steps`` before, although in each of those its own view saw the
  object's place (dead-reckoned back with the object's velocity, a block of
  ``(2 free_cells + 1)^2`` cells round the centre) free: not out of range, not occluded, not
  entering from the edge. Honest detectors miss an object now and then (the free cells a miss
  leaves), but not ``track_steps`` times in a row in the open (p_detect 0.95: 3e-7);
* ``vanish``: the reverse: an object it reported in ``track_steps`` reports in a row that it
  reports in none of the next ``confirm_steps + 1``, while each of those views sees the
  object's dead-reckoned place free (an erased object; p_detect 0.95: 3e-7 for five misses).

A break is evidence, not noise, so it *holds* the station out (``Screening`` excludes it) until
other agents vouch for what broke, with a box within ``vouch_m`` of the claim: for a ``jump``,
a box where it says it is; for ``vanish``, one of its objects that another agent reports too;
for ``appear``, the appeared object, followed in its own reports (dead-reckoned through up to
``confirm_steps`` misses), seen by another agent, or no longer reported. A liar whose lie stays
(a shifted position, a ghost, erased cars) stays out; an honest station flagged by chance is
back as soon as another agent sees it (``hold_max_s`` bounds a hold when no one may ever).
The vouching boxes are those of the agents not excluded after the last step.

A station's history restarts after a gap longer than ``max_gap_s`` (or a stamp going back), so
a station coming back, or a stamp attack's jump in time, is not read as a jump in space.
Cost per agent and step: a few array operations on its <= 2 track_steps reports and <= 30
objects; the block tests index the stored (bit-packed) free cells directly (no loop over cells).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from cp_schemas.geometry.grid import GridSpec

from .fov import VISIBLE_FREE, AgentView
from .inputs import AgentInput

__all__ = ["Continuity", "ContinuityParams", "CONTINUITY_CAUSES"]

CONTINUITY_CAUSES = ("jump", "appear", "vanish")


@dataclass(frozen=True)
class ContinuityParams:
    jump_m: float = 2.0  # 0: no jump check
    track_steps: int = 5
    confirm_steps: int = 4
    match_m: float = 2.5
    free_cells: int = 1
    objects: bool = True  # the appear / vanish checks
    max_gap_s: float = 0.5
    vouch_m: float = 1.5  # another agent's box this close vouches for a claim
    hold_max_s: float = 0.0  # a hold ends after this long even if no one vouched (0: never)


@dataclass
class _Entry:
    t_s: float
    pose: np.ndarray  # (4,) x, y, vx, vy as reported
    objs: np.ndarray  # (n, 4) x, y, vx, vy as reported (map frame)
    r0: int
    c0: int
    free: np.ndarray  # its view's VISIBLE_FREE cells, bit-packed along rows (1/8 of the labels' bytes)
    width: int  # columns of its label window


def _matched(a: _Entry, b: _Entry, gate: float) -> np.ndarray:
    """For each of ``a``'s objects: does ``b`` report one within ``gate`` of where it has moved?"""
    if len(a.objs) == 0 or len(b.objs) == 0:
        return np.zeros(len(a.objs), dtype=bool)
    at = a.objs[:, :2] + a.objs[:, 2:4] * (b.t_s - a.t_s)
    d2 = ((at[:, None, :] - b.objs[None, :, :2]) ** 2).sum(axis=2)
    return np.asarray(d2.min(axis=1) <= gate * gate)


def _free(spec: GridSpec, src: _Entry, at: _Entry, h: int) -> np.ndarray:
    """For each of ``src``'s objects: is the block round its place at ``at``'s time free in ``at``'s view?"""
    if len(src.objs) == 0:
        return np.zeros(0, dtype=bool)
    xy = src.objs[:, :2] + src.objs[:, 2:4] * (at.t_s - src.t_s)
    r, c = spec.world_to_cell(xy[:, 0], xy[:, 1])
    d = np.arange(-h, h + 1)
    rr = (r - at.r0)[:, None, None] + d[None, :, None]
    cc = (c - at.c0)[:, None, None] + d[None, None, :]
    hh, ww = at.free.shape[0], at.width
    if hh == 0 or ww == 0:
        return np.zeros(len(src.objs), dtype=bool)
    inside = (rr >= 0) & (rr < hh) & (cc >= 0) & (cc < ww)
    rr, cc = np.clip(rr, 0, hh - 1), np.clip(cc, 0, ww - 1)
    bit = (at.free[rr, cc >> 3] >> (7 - (cc & 7))) & 1
    return np.asarray(((bit == 1) & inside).all(axis=(1, 2)))


@dataclass
class _Hold:
    """Why a station is held out, until others vouch for it."""

    since_ns: int
    jump: bool = False  # until another agent's box lies at its claimed position
    vanish: bool = False  # until one of its objects is another agent's box too
    ghosts: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # appeared objects, at its last report
    misses: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    t_s: float = 0.0  # the time ``ghosts`` are at


def _near(xy: np.ndarray, boxes: np.ndarray, gate: float) -> np.ndarray:
    """For each point of ``xy``: is a box of ``boxes`` within ``gate``?"""
    if len(xy) == 0 or len(boxes) == 0:
        return np.zeros(len(xy), dtype=bool)
    return np.asarray((((xy[:, None, :2] - boxes[None, :, :2]) ** 2).sum(axis=2)).min(axis=1) <= gate * gate)


def _step(tracks: np.ndarray, misses: np.ndarray, t_s: float, e: _Entry, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """Objects followed from time ``t_s`` into report ``e``: each becomes every object ``e``
    reports within ``gate`` of where it has moved (several, when objects pass close: no
    identities, so no guess which one it is), or, with none, its dead-reckoned place with one
    more miss. Tracks on one reported object merge."""
    at = tracks.copy()
    at[:, :2] += at[:, 2:4] * (e.t_s - t_s)
    if len(e.objs) == 0 or len(at) == 0:
        return at, misses + 1
    near = ((at[:, None, :2] - e.objs[None, :, :2]) ** 2).sum(axis=2) <= gate * gate
    hit = near.any(axis=1)
    seen = near.any(axis=0)
    return np.concatenate([e.objs[seen], at[~hit]]), np.concatenate(
        [np.zeros(int(seen.sum()), dtype=np.int64), misses[~hit] + 1]
    )


def _narrow(cand: np.ndarray, tests: list[Callable[[], np.ndarray]]) -> np.ndarray:
    """``cand`` and each test in turn, stopping once no candidate is left (the tests are lazy)."""
    for test in tests:
        if not cand.any():
            break
        cand = cand & test()
    return cand


class Continuity:
    """Per-station history of its own reports and holds; ``check`` gives each agent's breaks
    this step and whether it is held out."""

    def __init__(self, params: ContinuityParams, spec: GridSpec) -> None:
        self.p = params
        self.spec = spec
        self.hist: dict[int, deque[_Entry]] = {}
        self.holds: dict[int, _Hold] = {}

    def forget(self, station_id: int) -> None:
        self.hist.pop(station_id, None)
        self.holds.pop(station_id, None)

    def check(
        self, t_ns: int, agents: list[AgentInput], views: list[AgentView], witness: list[bool]
    ) -> tuple[list[list[str]], list[bool]]:
        """(each agent's breaks this step, whether it is held out). ``witness``: the agents whose
        boxes may vouch for a held one (those not excluded after the last step)."""
        p = self.p
        keep = max(2 * p.track_steps, p.track_steps + p.confirm_steps + 1)
        out, fresh = [], []
        for a, v in zip(agents, views):
            objs = np.asarray(a.objects, dtype=np.float64).reshape(-1, 8)[:, :4]
            free = np.packbits(v.labels == VISIBLE_FREE, axis=1)
            e = _Entry(a.t_ns * 1e-9, np.array([a.x, a.y, a.vx, a.vy]), objs, v.r0, v.c0, free, v.labels.shape[1])
            h = self.hist.get(a.station_id)
            if h is None or not (0.0 < e.t_s - h[-1].t_s <= p.max_gap_s):
                h = self.hist[a.station_id] = deque(maxlen=keep)
            h.append(e)
            causes = []
            if p.jump_m > 0 and self._jump(list(h)) > p.jump_m:
                causes.append("jump")
            ghosts = np.zeros((0, 4))
            if p.objects:
                found, ghosts = self._objects(list(h))
                causes += found
            out.append(causes)
            fresh.append((e, ghosts))
        boxes = [e.objs for e, _ in fresh]
        held = []
        for i, (a, (e, ghosts)) in enumerate(zip(agents, fresh)):
            others = [b for j, b in enumerate(boxes) if j != i and witness[j]]
            held.append(self._hold(t_ns, a.station_id, e, out[i], ghosts, np.concatenate([np.zeros((0, 4)), *others])))
        return out, held

    def _hold(self, t_ns: int, sid: int, e: _Entry, causes: list[str], ghosts: np.ndarray, others: np.ndarray) -> bool:
        """Start, extend or release station ``sid``'s hold; True while it is held."""
        p, hd = self.p, self.holds.get(sid)
        if hd is not None and len(hd.ghosts):
            hd.ghosts, hd.misses = self._follow(hd, e, others)
        if causes:
            hd = self.holds.setdefault(sid, _Hold(t_ns))
            hd.jump |= "jump" in causes
            hd.vanish |= "vanish" in causes
            ghosts = ghosts[~_near(ghosts, others, p.vouch_m) & ~_near(ghosts, hd.ghosts, p.match_m)]
            hd.ghosts = np.concatenate([hd.ghosts, ghosts])
            hd.misses = np.concatenate([hd.misses, np.zeros(len(ghosts), dtype=np.int64)])
        if hd is None:
            return False
        hd.t_s = e.t_s
        if hd.jump and _near(e.pose[None, :2], others, p.vouch_m)[0]:
            hd.jump = False  # another agent sees a car where it says it is
        if hd.vanish and _near(e.objs, others, p.vouch_m).any():
            hd.vanish = False  # it reports what others report again
        expired = p.hold_max_s > 0 and t_ns - hd.since_ns >= p.hold_max_s * 1e9
        if expired or not (hd.jump or hd.vanish or len(hd.ghosts)):
            del self.holds[sid]
            return False
        return True

    def _follow(self, hd: _Hold, e: _Entry, others: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The held station's appeared objects moved on to its report ``e``; kept while it still
        reports them and no one else does."""
        at, misses = _step(hd.ghosts, hd.misses, hd.t_s, e, self.p.match_m)
        stay = (misses <= self.p.confirm_steps) & ~_near(at, others, self.p.vouch_m)  # gone, or others see it too
        return at[stay], misses[stay]

    def _jump(self, h: list[_Entry]) -> float:
        """Distance between the two halves' dead-reckoned positions (0 with too short a history)."""
        n = self.p.track_steps
        if len(h) < 2 * n:
            return 0.0
        w = h[-2 * n :]
        t = np.array([e.t_s for e in w])
        pv = np.array([e.pose for e in w])
        seg = 0.5 * (pv[1:, 2:] + pv[:-1, 2:]) * np.diff(t)[:, None]
        ahead = np.concatenate([np.cumsum(seg[::-1], axis=0)[::-1], np.zeros((1, 2))])
        dr = pv[:, :2] + ahead  # every report moved on to the newest one's time
        return float(np.hypot(*(dr[n:].mean(axis=0) - dr[:n].mean(axis=0))))

    def _objects(self, h: list[_Entry]) -> tuple[list[str], np.ndarray]:
        """(``appear`` / ``vanish`` causes, the appeared objects as the newest report has them)."""
        n, m, g, b = self.p.track_steps, self.p.confirm_steps, self.p.match_m, self.p.free_cells
        ghosts = np.zeros((0, 4))
        if len(h) < n + m + 1:
            return [], ghosts
        mid = h[-m - 1]
        before, after = h[-m - 1 - n : -m - 1], h[-m:]
        out = []
        sp = self.spec
        # most objects fail the first test (seen in the last report; still reported): stop early
        new = _narrow(
            np.ones(len(mid.objs), dtype=bool),
            [partial(lambda e: ~_matched(mid, e, g), e) for e in before[::-1]]
            + [partial(_matched, mid, e, g) for e in after]
            + [partial(_free, sp, mid, e, b) for e in before],
        )
        if new.any():
            out.append("appear")
            ghosts, misses, t = mid.objs[new], np.zeros(int(new.sum()), dtype=np.int64), mid.t_s
            for e in after:  # report by report: a turning car's object drifts off a longer dead reckoning
                ghosts, misses = _step(ghosts, misses, t, e, g)
                t = e.t_s
        last, later = before[-1], [mid, *after]
        gone = _narrow(
            np.ones(len(last.objs), dtype=bool),
            [partial(lambda e: ~_matched(last, e, g), e) for e in later]
            + [partial(_matched, last, e, g) for e in before[:-1]]
            + [partial(_free, sp, last, e, b) for e in later],
        )
        if gone.any():
            out.append("vanish")
        return out, ghosts
