"""The evaluation runner: simulate once per seed, sense once per noise level, fuse per run.

Pipeline (all in-process, no bus):

1. ``simulate``: libsumo in lock-step for ``duration`` s; every step's vehicle table is kept.
2. ``sense``: fresh ``VirtualSensor``s (seeded by (seed, station)) turn the tables into every
   connected agent's view at every step, once per (noise level, misbehaviour) and cached; the
   same seed gives the same standard-normal draws at every noise level (common random numbers).
3. ``fuse_run``: a ``FusionCore`` (the live server's core) for one set of agents fuses every
   ``fusion_every``-th step; per frame we keep only the confusion counts over the area of
   interest (and a snapshot frame when asked). Identical runs are computed once: the six-agent
   set is the same for every ego, so it is fused once per noise level and scored six times.
4. ``evaluate``: each (ego, configuration, noise) evaluation picks its frames — the ego's time
   of presence, i.e. the steps at which the ego is in the simulation and inside the region —
   and aggregates every metric by its time-normalised AUC; the table averages over egos.

Modules by job: ``world`` (SUMO run, grid, AOI, truth, configurations), ``sensing``,
``variants`` (name -> FusionConfig), ``calibration``, ``fusion_runs`` (one run, scored; the
worker pool), ``aggregate`` (per-evaluation AUCs and tables); this module drives them.

Parallel over fusion runs with ``multiprocessing`` forkserver workers, each handed the run
state (world, views, evidence tables) once when it starts.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from cp_schemas.errors import NothingToScore

from .aggregate import aggregate, tables_by_variant
from .calibration import calibrate_sensor_model, calibrate_tables
from .fusion_runs import COUNT_KEYS, RunState, fuse_run, imap_runs
from .sensing import sense
from .variants import STUDY, VARIANTS, base_overrides, calibration_key, fusion_config, variant_setup
from .world import (
    CONFIGS,
    EvalParams,
    World,
    build_world,
    cp3_partners,
    fusion_steps,
    members,
    misbehaving_station,
    scored_frames,
    simulate,
)

__all__ = [
    "EvalParams",
    "World",
    "simulate",
    "build_world",
    "run_evaluation",
    "VARIANTS",
    "STUDY",
    "CONFIGS",
    "Progress",
    "calibrate_sensor_model",
    "sense",
    "fuse_run",
    "fusion_config",
    "base_overrides",
    "COUNT_KEYS",
    "RunState",
    "members",
    "cp3_partners",
    "misbehaving_station",
    "fusion_steps",
]


class Progress:
    """A one-line progress bar on stderr (no dependency)."""

    def __init__(self, total: int, label: str, enabled: bool = True, width: int = 30) -> None:
        self.total, self.label, self.enabled, self.width = max(total, 1), label, enabled, width
        self.n = 0
        self.t0 = time.monotonic()
        self._draw()

    def update(self, k: int = 1) -> None:
        self.n += k
        self._draw()

    def _draw(self) -> None:
        if not self.enabled:
            return
        el = time.monotonic() - self.t0
        frac = self.n / self.total
        eta = el / frac - el if frac > 0 else float("nan")
        bar = "#" * int(self.width * frac) + "." * (self.width - int(self.width * frac))
        sys.stderr.write(
            f"\r{self.label} [{bar}] {self.n}/{self.total} {el:5.0f}s"
            + (f" eta {eta:4.0f}s" if math.isfinite(eta) else "")
            + " "
        )
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def run_evaluation(p: EvalParams, world: World | None = None, views: list[dict] | None = None) -> dict:
    """Run every (variant, ego, configuration, noise) evaluation; return the results dict."""
    t0 = time.monotonic()
    state, egos, timing = prepare(p, world, views)
    world = state.world
    evals, task_list, snap_cfg = plan_runs(world, p, egos)
    steps, times, scored = scored_frames(world, p, egos)
    if p.scored_frames_only:
        state.frames = scored_frames_per_run(evals, scored, len(steps))
    results: dict[tuple, np.ndarray] = {}
    snaps: dict[str, dict] = {}
    usage: dict[int, tuple[float, float]] = {}
    fused = 0
    bar = Progress(len(task_list), "cp-eval fusion runs", p.progress)
    t2 = time.monotonic()
    for task, counts, snap, n in imap_runs(state, task_list, p.jobs, usage):
        results[(task[0], task[1], task[2])] = counts
        fused += n
        if snap is not None:
            snaps[snap_cfg[task]] = snap
        bar.update()
    bar.close()
    timing["fuse"] = time.monotonic() - t2
    timing["cpu_workers"] = sum(cpu for cpu, _ in usage.values())
    per_eval = aggregate(evals, results, scored, times, p.fusion_every * world.step_s)
    by_variant = tables_by_variant(per_eval, p.variants, p.configs, p.noises)
    timing["total"] = time.monotonic() - t0
    res = {
        "evaluations": sum(1 for r in per_eval if r["variant"] == p.variants[0]),
        "evaluations_total": len(per_eval),
        "fusion_runs": len(task_list),
        "fused_frames": fused,
        "peak_rss_workers_mb": [rss for _, rss in usage.values()],
        "table": by_variant[p.variants[0]],
        "variants": {v: {"description": VARIANTS[v], "table": by_variant[v]} for v in p.variants},
        "per_evaluation": [{k: val for k, val in r.items() if k != "_series"} for r in per_eval],
        "params": run_params(p, state, egos),
        "timing_s": timing,
    }
    res["_series"] = [r for r in per_eval if r["variant"] == p.variants[0]]
    res["_snapshots"] = snaps
    return res


def scored_frames_per_run(evals: list[tuple], scored: dict[int, np.ndarray], n: int) -> dict[tuple, np.ndarray]:
    """(variant, noise, members) -> the fusion frames any evaluation of that run scores."""
    out: dict[tuple, np.ndarray] = {}
    for v, noise, e, _c, mem in evals:
        key = (v, noise, mem)
        out[key] = out.get(key, np.zeros(n, dtype=bool)) | scored[e]
    return out


def prepare(p: EvalParams, world: World | None, views: list[dict] | None) -> tuple[RunState, list[int], dict]:
    """The world (simulated unless given), the sensed views per (noise, misbehaviour) and the
    evidence tables of the calibrated variants; the egos; timings."""
    t0 = time.monotonic()
    if world is None:
        world = simulate(p)
    timing = {"simulate": time.monotonic() - t0}
    if not world.stations:
        raise NothingToScore("no connected vehicles in the run: check --connected / the scenario")
    egos = [s for s in world.stations if world.in_region[s].any()]
    if not egos:
        raise NothingToScore("no connected vehicle ever enters the evaluated region: nothing to score")
    t1 = time.monotonic()
    need = sorted({(float(n), variant_setup(v).misbehave) for v in p.variants for n in p.noises})
    if views is not None:  # given (a recorded log): one noise level, as recorded
        sensed = {(float(n), False): views for n in p.noises}
    else:
        sensed = {key: sense(world, p, *key) for key in need}
    timing["sense"] = time.monotonic() - t1
    t2 = time.monotonic()
    cal_keys = sorted({k for v in p.variants if (k := calibration_key(v)) is not None})
    if p.evidence_table is not None:
        tables = dict.fromkeys(cal_keys, p.evidence_table)
    else:
        tables = calibrate_tables(p, cal_keys)
    timing["evidence_calibration"] = time.monotonic() - t2
    return RunState(world, p, sensed, tables), egos, timing


def plan_runs(world: World, p: EvalParams, egos: list[int]) -> tuple[list[tuple], list[tuple], dict]:
    """Every evaluation, and the distinct fusion runs they need (an agent set is fused once per
    variant and noise, whatever ego it is scored for); the snapshot run of each configuration."""
    steps = fusion_steps(p, len(world.tables))
    snap_steps = {}
    if p.snapshot and egos:  # first ego, middle of its presence, first noise level and variant
        pres = [k for k in steps if world.in_region[egos[0]][k]]
        if pres:
            snap_steps = {c: pres[len(pres) // 2] for c in p.configs}
    evals = []
    tasks: dict[tuple, None] = {}
    snap_cfg: dict[tuple, str] = {}
    for v in p.variants:
        for n in p.noises:
            for e in egos:
                for c in p.configs:
                    mem = members(world, e, c)
                    snap = None
                    if v == p.variants[0] and n == p.noises[0] and e == egos[0]:
                        snap = snap_steps.get(c)
                    evals.append((v, float(n), e, c, mem))
                    tasks.setdefault((v, float(n), mem, snap), None)
                    if snap is not None:
                        snap_cfg[(v, float(n), mem, snap)] = c
    # a run with a snapshot makes the same run without one redundant
    snap_runs = {(t[0], t[1], t[2]) for t in tasks if t[3] is not None}
    task_list = [t for t in tasks if t[3] is not None or (t[0], t[1], t[2]) not in snap_runs]
    task_list.sort(key=lambda t: -len(t[2]))  # biggest first: better load balance
    return evals, task_list, snap_cfg


def run_params(p: EvalParams, state: RunState, egos: list[int]) -> dict:
    """Every parameter of the run, as results.json states them."""
    world = state.world
    return {
        "sumocfg": str(p.sumocfg),
        "seed": p.seed,
        "duration_s": p.duration_s,
        "noises": list(p.noises),
        "configs": list(p.configs),
        "fusion_hz": 1.0 / (p.fusion_every * p.step_length),
        "sensor_model": list(p.sensor_model) if p.sensor_model else "core default (0.9, 0.1)",
        "warmup_s": p.warmup_s,
        "resolution_m": p.resolution,
        "region": world.region.to_dict(),
        "aoi_cells": int(world.aoi.sum()),
        "sensor": p.sensor.model_dump(),
        "stations": world.stations,
        "egos": egos,
        "cp3_partners": {str(e): cp3_partners(world, e) for e in egos},
        "misbehaving_station": misbehaving_station(world),
        "misbehave_bias_m": list(p.misbehave_bias),
        "evidence_tables": {key: t.model_dump(mode="json") for key, t in state.tables.items()},
    }
