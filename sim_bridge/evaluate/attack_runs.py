"""cp-eval --attacks, the runs: each seeded attack of ``cp_schemas.attacks`` mounted by one
connected agent, fused by the live cp-fusion configuration without and with misbehaviour
screening (each said explicitly, whatever the default), beside the same run with no attack.

Scoring choices (declared here, in results.json and in docs/evaluation.md):

* **inputs**: the evaluation's SUMO run and virtual sensors (``sense_views``: the wire views a
  live cp-agent sends), localization σ ``noise``; the attacker's views go through
  ``Attack.apply`` exactly as ``cp-agent --attack`` does (seed: 1000·seed + station), honest
  before ``start_s``, attacking from then on (replay's memory fills from the start).
* **configurations**: ``live-screening`` (cp-fusion --no-fusion.screening: no mitigation) and
  ``live+screening`` (cp-fusion --fusion.screening); the no-attack run adds ``live+trust``
  (--fusion.trust-weighting --no-fusion.screening) for the trust levels of honest agents.
* **liars**: the attacker; for ``sybil`` its invented stations (the attacker's own identity,
  which sends its honest view, is neither liar nor honest). **Honest**: every other agent.
* **detected**, per agent and window (``window_steps`` fusion steps = 1 s, from ``start_s``):
  its ``AgentReliability.excluded`` (screening removed its evidence from the grid) is true in at
  least half of the window's steps in which it is fused. Windows in which an agent is never
  fused do not count.
* **time to detect**: attack start to the first step in which the liar (sybil: every invented
  station) is excluded.
* **attacked cells**, per step: cells of the area of interest whose decision (p > 0.5 occupied,
  < 0.5 free, 0.5 unknown) in the unmitigated attacked run differs from the no-attack run.
  Damage: occupied recall and precision on them against the truth (unknown cells left out, as
  in every other score), pooled over steps, for no attack / attacked / attacked + screening.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from cp_fusion_server.adapters import agent_input
from cp_fusion_server.core import FusionCore
from cp_schemas import attacks

from .metrics import confusion
from .variants import fusion_config
from .world import EvalParams, World, fusion_steps

__all__ = [
    "AttackSetup",
    "AttackState",
    "attack_run",
    "attackers_of",
    "liars_of",
    "WINDOW_STEPS",
    "NONE",
    "SCREENED",
    "UNSCREENED",
]

WINDOW_STEPS = 10
NONE = "none"  # the task kind of the run with no attack
SCREENED = "live+screening"  # the shipped default with screening on
UNSCREENED = "live-screening"  # the same without screening: no mitigation


@dataclass
class AttackSetup:
    """What an attack evaluation runs: attack types, attackers per type, start, σ."""

    types: tuple[str, ...] = tuple(attacks.DEFAULTS)
    attackers: int = 2
    start_s: float = 10.0
    noise: float = 0.5
    window_steps: int = WINDOW_STEPS


@dataclass
class AttackState:
    """What every run of one seed reads (a worker receives it once)."""

    world: World
    params: EvalParams
    views: list[dict]  # per step {station: models.AgentView}, honest
    setup: AttackSetup
    honest_dec: dict[int, np.ndarray] | None = None  # step -> decisions of the no-attack run (None: rerun it)


def attackers_of(world: World, p: EvalParams, n: int) -> list[int]:
    """The rule: the ``n`` connected stations with the most fusion steps inside the region
    (ties: the lower id). Deterministic under the seed."""
    steps = fusion_steps(p, len(world.tables))
    score = [(-int(world.in_region[s][steps].sum()), s) for s in world.stations]
    return [s for _, s in sorted(score)[:n]]


def liars_of(kind: str, attacker: int | None) -> tuple[set[int], set[int]]:
    """(liar stations, stations scored neither way) of a run."""
    if attacker is None:
        return set(), set()
    if kind == "sybil":
        n = max(1, int(attacks.DEFAULTS["sybil"][0]))
        return {attacks.sybil_id(attacker, k) for k in range(n)}, {attacker}
    return {attacker}, set()


@dataclass
class _Tally:
    """Per-run counts the aggregation needs (small: no grids)."""

    windows: dict[tuple[int, int], list[int]] = field(default_factory=dict)  # (station, w) -> [fused, excluded]
    effective: set[int] = field(default_factory=set)  # windows with attacked cells
    first_all_excluded_s: float | None = None
    damage: dict[str, list[int]] = field(default_factory=dict)  # config -> [tp, fp, fn] on attacked cells
    attacked_cells: int = 0
    trust: dict[str, list[float]] = field(default_factory=dict)  # config -> honest agents' trust per step
    grid: dict[str, list[int]] = field(default_factory=dict)  # config -> [tp, fp, fn, tn] over the AOI
    dec: dict[int, np.ndarray] = field(default_factory=dict)  # no-attack run: step -> live decisions


def _inputs(world: World, views: dict, k: int, attack: attacks.Attack | None, attacker: int | None, on: bool):
    """(honest inputs, attacked inputs) of step ``k``: the agents present and on the grid."""
    gx0, gy0, gx1, gy1 = world.spec.extent
    honest, attacked = [], []
    for s in sorted(views):
        if not world.present[s][k]:
            continue
        sent = [views[s]]
        if s == attacker and attack is not None:
            out = attack.apply(views[s])  # every step: replay remembers from the start
            sent = out if on else sent
        for v in sent:
            if gx0 <= v.ego.x < gx1 and gy0 <= v.ego.y < gy1:
                attacked.append(agent_input(v))
        v = views[s]
        if gx0 <= v.ego.x < gx1 and gy0 <= v.ego.y < gy1:
            honest.append(agent_input(v))
    return honest, attacked


def attack_run(state: AttackState, task: tuple[str, int | None]) -> tuple[tuple[str, int | None], dict]:
    """One run: ``(kind, attacker)``; kind ``none`` is the run with no attack."""
    kind, attacker = task
    cpu0 = time.process_time()
    world, p, setup = state.world, state.params, state.setup
    names: tuple[str, ...] = (UNSCREENED, SCREENED, "live+trust") if kind == NONE else ("honest", UNSCREENED, SCREENED)
    if kind != NONE and state.honest_dec is not None:
        names = names[1:]  # the no-attack decisions come with the state
    cores = {
        n: FusionCore(fusion_config(world, p, UNSCREENED if n == "honest" else n, {}), world.static) for n in names
    }
    attack = attacks.parse(kind, 1000 * p.seed + attacker) if attacker is not None else None
    liars, neither = liars_of(kind, attacker)
    step_ns = int(round(world.step_s * 1e9))
    start = int(round(setup.start_s / world.step_s))
    tally = _Tally()
    for k in fusion_steps(p, len(world.tables)):
        honest, attacked = _inputs(world, state.views[k], k, attack, attacker, k >= start)
        if not honest or k < start:
            for n, c in cores.items():  # filters and suspicion settle before scoring
                if honest:
                    c.step((k + 1) * step_ns, honest if n == "honest" or kind == NONE else attacked)
            continue
        outs = {
            n: c.step((k + 1) * step_ns, honest if n == "honest" or kind == NONE else attacked)
            for n, c in cores.items()
        }
        w = (k - start) // setup.window_steps
        dec = {n: np.sign(out.probability[world.crop] - 0.5).astype(np.int8) for n, out in outs.items()}
        if kind == NONE:
            tally.dec[k] = dec[UNSCREENED]
        elif "honest" not in dec:
            assert state.honest_dec is not None
            dec["honest"] = state.honest_dec[k]
        _score_step(tally, world, k, w, outs, dec, (liars, neither), kind, (k - start) * world.step_s)
    summ = {**_summary(tally), "liars": sorted(liars), "cpu_s": time.process_time() - cpu0}
    return task, summ | ({"_dec": tally.dec} if kind == NONE else {})


def _score_step(
    tally: _Tally, world: World, k: int, w: int, outs: dict, dec: dict, who: tuple, kind: str, t_s: float
) -> None:
    liars, neither = who
    truth = world.truth[k]
    aoi = world.aoi
    scr = outs[SCREENED]
    for r in scr.reports:
        if r.station_id in neither:
            continue
        cell = tally.windows.setdefault((r.station_id, w), [0, 0])
        cell[0] += 1
        cell[1] += int(r.excluded)
    if liars and tally.first_all_excluded_s is None:
        ex = {r.station_id for r in scr.reports if r.excluded}
        if liars <= ex:
            tally.first_all_excluded_s = t_s
    if kind == NONE:
        for n, out in outs.items():
            tally.trust.setdefault(n, []).extend(r.trust_weight for r in out.reports)
            c = confusion(out.probability[world.crop], truth, out.joint_fov[world.crop], aoi)
            tally.grid[n] = [
                a + b for a, b in zip(tally.grid.get(n, [0, 0, 0, 0]), (c["tp"], c["fp"], c["fn"], c["tn"]))
            ]
        return
    mask = aoi & (dec[UNSCREENED] != dec["honest"])
    n_m = int(np.count_nonzero(mask))
    if n_m == 0:
        return
    tally.effective.add(w)
    tally.attacked_cells += n_m
    for n, d in dec.items():
        tp = int(np.count_nonzero(mask & (d > 0) & truth))
        fp = int(np.count_nonzero(mask & (d > 0) & ~truth))
        fn = int(np.count_nonzero(mask & (d < 0) & truth))
        tally.damage[n] = [a + b for a, b in zip(tally.damage.get(n, [0, 0, 0]), (tp, fp, fn))]


def _summary(t: _Tally) -> dict:
    """Plain JSON-able counts (the parent aggregates them over attackers and seeds)."""
    return {
        "windows": [[s, w, n, e] for (s, w), (n, e) in sorted(t.windows.items())],
        "effective_windows": sorted(t.effective),
        "time_to_detect_s": t.first_all_excluded_s,
        "damage": t.damage,
        "attacked_cells": t.attacked_cells,
        "trust": {
            n: [float(np.mean(v)), float(np.mean(np.asarray(v) >= 0.9)), float(np.min(v))]
            for n, v in t.trust.items()
            if v
        },
        "grid": t.grid,
    }
