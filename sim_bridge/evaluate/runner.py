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

Parallel over fusion runs with ``multiprocessing`` (fork: workers inherit the cached tables and
views copy-on-write).
"""
from __future__ import annotations

import math
import multiprocessing as mp
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cp_fusion_server.core import AgentInput, FusionConfig, FusionCore, SensorModel
from cp_schemas.geometry.grid import GridSpec
from sim_bridge.world.sensors import Occluders, SensorConfig, SensorScene, VirtualSensor
from sim_bridge.world.truth import TruthFrames, occluder_grid

from .aoi import Region, net_file_of, region_mask, road_surface
from .locaware import (
    CalSoftCore,
    CoopLocAwareCore,
    CoopLocCore,
    LocAwareCore,
    RegisterCore,
    _pf_sigma,
    calibrated_table,
    soft_bins,
)
from .metrics import METRICS, auc, metrics_from_counts

__all__ = ["EvalParams", "World", "simulate", "run_evaluation", "VARIANTS", "Progress"]

COUNT_KEYS = ("aoi", "seen", "unknown", "tp", "fp", "fn", "tn")
CONFIGS = ("ego", "cp3", "cp6")
# variant name -> description (baseline = the paper's method)
VARIANTS = {
    "baseline": "the paper's method (reset tracking, binary labels)",
    "predict": "BOF-style predict tracking (tau 1 s)",
    "delay100": "CPMs 100 ms old, no compensation",
    "delay100+comp": "CPMs 100 ms old, latency compensation",
    "delay200": "CPMs 200 ms old, no compensation",
    "delay200+comp": "CPMs 200 ms old, latency compensation",
    "delay300": "CPMs 300 ms old, no compensation",
    "delay300+comp": "CPMs 300 ms old, latency compensation",
    "misbehave": "one agent of six reports a biased position, baseline fusion",
    "misbehave+trust": "same inputs, trust weighting",
    "locaware": "localization-uncertainty-aware soft evidence (sim_bridge.evaluate.locaware)",
    "register": "uncertainty-bounded grid registration of each agent to the others, then binary evidence",
    "coloc": "cooperative localization: each agent's report fused with the others' detections of it",
    "coloc+locaware": "cooperative localization, then the soft-evidence sensor model",
    "predict+locaware": "predict tracking with the soft-evidence sensor model",
    "pfmatch": "particle-filter kinematics matched to the simulator (no lateral-slip term)",
    "pfmatch+locaware": "matched particle-filter kinematics + the soft-evidence sensor model",
    "pfmatch+coloc+locaware": "matched kinematics + cooperative localization + soft evidence",
    "pfmatch+register": "matched kinematics + grid registration",
    "pfmatch+register+locaware": "matched kinematics + grid registration + soft evidence (residual ½ cell)",
    "calsoft": "soft evidence with a calibrated (label, full-σ blur) sensor model",
    "pfmatch+calsoft": "matched kinematics + the calibrated soft-evidence sensor model",
    "pfmatch+calsoft+prior": "matched kinematics + calibrated soft evidence + the measured occupancy prior",
    "pfmatch+calocc": "matched kinematics + calibrated graded occupied claims, binary free labels",
    "pfmatch+calocc+prior": "pfmatch+calocc + the measured occupancy prior",
}
#: what ``cp-eval --study`` runs beside the baseline
STUDY = ("predict", "delay100", "delay100+comp", "delay200", "delay200+comp", "delay300", "delay300+comp",
         "misbehave", "misbehave+trust", "locaware", "register", "coloc", "pfmatch", "pfmatch+locaware",
         "pfmatch+calocc+prior")
# SUMO moves a vehicle's centre along its heading; the paper's model adds a lateral speed
# v·tan(φ)/2 = ω·l/2 at the reference point. A vanishing wheelbase removes that term.
PF_MATCHED = {"wheelbase": 0.01}


@dataclass
class EvalParams:
    sumocfg: Path
    seed: int = 42
    duration_s: float = 120.0
    noises: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5, 2.0)
    configs: tuple[str, ...] = CONFIGS
    variants: tuple[str, ...] = ("baseline",)
    step_length: float = 0.1
    fusion_every: int = 1          # fuse every SUMO step: 10 Hz, the live server's 100 ms period
    warmup_s: float = 5.0          # frames before this are fused (filters settle) but not scored
    resolution: float = 0.5
    region: Region | None = None   # None: the whole network
    sensor: SensorConfig = field(default_factory=SensorConfig)
    connected: str = "type:connected"
    misbehave_bias: tuple[float, float] = (4.0, 0.0)
    sensor_model: tuple[float, float] | None = None  # (P(M=1|A=1), P(M=1|A=0)); None: core default
    jobs: int = 1
    snapshot: bool = True
    progress: bool = True
    occluder_map: str | None = None  # occluder type map: None/default | all | a rules file
    settle_s: float = 0.0            # SUMO runs this long before the first recorded step


# ---------------------------------------------------------------------------------- world
@dataclass
class World:
    """Everything a fusion run needs that does not depend on the noise level."""

    step_s: float
    tables: list[np.ndarray]
    occluders: Occluders
    stations: list[int]
    spec: GridSpec                    # full fusion grid (AOI bbox + sensor range)
    crop: tuple[slice, slice]         # the AOI bbox inside it
    aoi: np.ndarray                   # bool, crop shape
    static: np.ndarray                # bool, full grid
    region: Region
    truth: TruthFrames | dict = field(default_factory=dict)   # step -> bool crop, on demand
    present: dict[int, np.ndarray] = field(default_factory=dict)  # station -> bool per step (sim)
    in_region: dict[int, np.ndarray] = field(default_factory=dict)  # station -> bool per step
    pos: dict[int, np.ndarray] = field(default_factory=dict)       # station -> (steps, 2), NaN absent


def simulate(p: EvalParams) -> World:
    """Run SUMO once (libsumo, lock-step) and prepare grids, AOI, truth and presence."""
    from sim_bridge.world.occluder_types import load_type_map
    from sim_bridge.world.region import crop_rows, keep_box
    from sim_bridge.world.sumo_world import SumoWorld

    n_steps = int(round(p.duration_s / p.step_length))
    box = keep_box(p.region, p.sensor.range_m)
    w = SumoWorld(p.sumocfg, seed=p.seed, connected=p.connected, step_length=p.step_length,
                  occluder_map=load_type_map(p.occluder_map), occluder_box=box, count_region=p.region)
    try:
        w.step(int(round(p.settle_s / p.step_length)))
        tables = [crop_rows(w.step(), box) for _ in range(n_steps)]
        occluders = w.occluders
    finally:
        w.close()
    return build_world(p, tables, occluders, net_file_of(p.sumocfg))


def build_world(p: EvalParams, tables: list[np.ndarray], occluders: Occluders, net: Path | None) -> World:
    """World from per-step vehicle tables (SUMO or a log). ``net`` None: AOI = whole region."""
    from cp_fusion_server.core import GridSpec

    n_steps = len(tables)
    if p.region is not None:
        region = p.region
    elif net is not None:
        import sumolib

        (x0, y0, x1, y1) = sumolib.net.readNet(str(net)).getBoundary()
        region = Region((x0 + x1) / 2, (y0 + y1) / 2, None, (x0, y0, x1, y1))
    else:
        xs = np.concatenate([t["x"] for t in tables if len(t)] or [np.zeros(1)])
        ys = np.concatenate([t["y"] for t in tables if len(t)] or [np.zeros(1)])
        region = Region(0, 0, None, (float(xs.min()) - 5, float(ys.min()) - 5, float(xs.max()) + 5, float(ys.max()) + 5))
    bx0, by0, bx1, by1 = region.bbox()
    pad = p.sensor.range_m
    spec = GridSpec.from_region(bx0 - pad, by0 - pad, bx1 + pad, by1 + pad, p.resolution)
    c0 = int(round(pad / p.resolution))
    r0 = c0
    w_c = int(math.ceil((bx1 - bx0) / p.resolution - 1e-9))
    h_c = int(math.ceil((by1 - by0) / p.resolution - 1e-9))
    crop = (slice(r0, r0 + h_c), slice(c0, c0 + w_c))
    static = occluder_grid(occluders.polygons, spec).astype(bool)
    surface = road_surface(net, spec) if net is not None else np.ones(spec.shape, dtype=bool)
    aoi = surface & region_mask(spec, region) & ~static
    stations = sorted({int(s) for t in tables for s in t["station_id"][t["connected"]]})
    world = World(p.step_length, tables, occluders, stations, spec, crop, aoi[crop], static, region)
    for s in stations:
        pos = np.full((n_steps, 2), np.nan)
        for k, t in enumerate(tables):
            i = np.flatnonzero(t["station_id"] == s)
            if len(i):
                pos[k] = (t["x"][i[0]], t["y"][i[0]])
        world.pos[s] = pos
        world.present[s] = np.isfinite(pos[:, 0])
        world.in_region[s] = world.present[s] & region.contains(np.nan_to_num(pos[:, 0], nan=1e9),
                                                                 np.nan_to_num(pos[:, 1], nan=1e9))
    # computed per frame when asked for: a dense grid per step is never held (issue: 19 GB)
    world.truth = TruthFrames(tables, spec, crop)
    return world


def fusion_steps(p: EvalParams, n_steps: int) -> list[int]:
    return list(range(p.fusion_every - 1, n_steps, p.fusion_every))


def cp3_partners(world: World, ego: int, n: int = 2) -> list[int]:
    """The rule for 'ego + two others': the n connected agents with the smallest mean distance
    to the ego over the ego's time of presence (steps where both exist; never together: last),
    ties broken by station id. Deterministic under the seed (it depends only on the SUMO run)."""
    mask = world.in_region[ego]
    scores = []
    for s in world.stations:
        if s == ego:
            continue
        both = mask & world.present[s]
        d = np.hypot(*(world.pos[s][both] - world.pos[ego][both]).T) if both.any() else np.array([])
        scores.append((float(d.mean()) if len(d) else math.inf, s))
    return [s for _, s in sorted(scores)[:n]]


def members(world: World, ego: int, config: str) -> tuple[int, ...]:
    if config == "ego":
        return (ego,)
    if config == "cp3":
        return tuple(sorted([ego] + cp3_partners(world, ego)))
    if config == "cp6":
        return tuple(world.stations)
    raise ValueError(f"unknown configuration {config!r} (ego, cp3, cp6)")


# ---------------------------------------------------------------------------------- views
_WORLD: World | None = None
_VIEWS: dict[tuple[float, bool], list[dict]] = {}
_PARAMS: EvalParams | None = None
_CALSOFT: dict[tuple, dict] = {}


def misbehaving_station(world: World) -> int:
    """The misbehaving agent of the trust study: the highest station id (documented rule)."""
    return max(world.stations)


def sense(world: World, p: EvalParams, noise: float, misbehave: bool = False) -> list[dict]:
    """Every connected agent's report at every step: list (step) of {station: AgentInput}."""
    base = p.sensor.model_copy(update={"loc_std": float(noise)})
    bad = misbehaving_station(world) if misbehave else None
    sensors = {}
    for s in world.stations:
        cfg = base
        if s == bad:
            cfg = base.model_copy(update={"loc_bias_x": p.misbehave_bias[0], "loc_bias_y": p.misbehave_bias[1]})
        sensors[s] = VirtualSensor(s, cfg, seed=p.seed)
    out = []
    step_ns = int(round(world.step_s * 1e9))
    for k, t in enumerate(world.tables):
        idx = np.flatnonzero(t["connected"])
        fr = {}
        if len(idx):
            scene = SensorScene(t)
            for i in idx:
                s = int(t["station_id"][i])
                fr[s] = agent_input(sensors[s].observe(scene, int(i), world.occluders, time_ns=(k + 1) * step_ns))
        out.append(fr)
    return out


def agent_input(o) -> AgentInput:
    e = o.ego
    c = o.sensor
    return AgentInput(
        station_id=o.station_id, t_ns=o.time_ns, x=float(e[0]), y=float(e[1]), yaw=float(e[2]),
        vx=float(e[3]), vy=float(e[4]), yaw_rate=float(e[5]), length=float(e[6]), width=float(e[7]),
        pos_std=float(e[8]), yaw_std=max(float(c.loc_yaw_std), 0.01),
        sensors=[(math.radians(c.fov_deg), c.range_m, c.mount_x, c.mount_y, c.mount_yaw)],
        objects=o.objects,
    )


def variant_setup(variant: str) -> tuple[dict, int, bool, str | bool]:
    """(FusionConfig overrides, delay in ms, misbehaving inputs?, core wrapper: False | name)."""
    if variant == "baseline":
        return {}, 0, False, False
    if variant == "predict":
        return {"tracking_mode": "predict"}, 0, False, False
    if variant.startswith("delay"):
        ms = int(variant[5:].split("+")[0])
        return ({"latency_compensation": True} if variant.endswith("+comp") else {}), ms, False, False
    if variant == "misbehave":
        return {}, 0, True, False
    if variant == "misbehave+trust":
        return {"trust_weighting": True}, 0, True, False
    if variant == "locaware":
        return {}, 0, False, "locaware"
    if variant == "register":
        return {}, 0, False, "register"
    if variant in ("coloc", "coloc+locaware"):
        return {}, 0, False, variant
    if variant == "predict+locaware":
        return {"tracking_mode": "predict"}, 0, False, "locaware"
    if variant == "pfmatch":
        return dict(PF_MATCHED), 0, False, False
    if variant == "pfmatch+locaware":
        return dict(PF_MATCHED), 0, False, "locaware"
    if variant == "pfmatch+coloc+locaware":
        return dict(PF_MATCHED), 0, False, "coloc+locaware"
    if variant == "pfmatch+register":
        return dict(PF_MATCHED), 0, False, "register"
    if variant == "pfmatch+register+locaware":
        return dict(PF_MATCHED), 0, False, "register+soft"
    if variant == "calsoft":
        return {}, 0, False, "calsoft"
    if variant in ("pfmatch+calsoft", "pfmatch+calsoft+prior", "pfmatch+calocc", "pfmatch+calocc+prior"):
        return dict(PF_MATCHED), 0, False, "calsoft"
    raise ValueError(f"unknown variant {variant!r}: {', '.join(VARIANTS)}")


# ---------------------------------------------------------------------------------- fusion
def _register_soft(cfg, static_occluders=None):
    return RegisterCore(cfg, static_occluders, soft=True)


def fuse_run(task: tuple) -> tuple:
    """One fusion run: (variant, noise, members, snapshot_step|None) -> per-frame counts."""
    variant, noise, mem, snap_step = task
    world, p = _WORLD, _PARAMS
    assert world is not None and p is not None
    over, delay_ms, misbehave, locaware = variant_setup(variant)
    views = _VIEWS[(float(noise), misbehave)]
    if p.sensor_model is not None:
        over = {"sensor_model": SensorModel(p_m1_given_a1=p.sensor_model[0], p_m1_given_a0=p.sensor_model[1]), **over}
    cfg = FusionConfig(grid=world.spec, seed=p.seed, **over)
    if locaware == "calsoft":
        cal = _CALSOFT[_calsoft_key(variant, noise)]
        core = CalSoftCore(cfg, static_occluders=world.static,
                           table=cal["table_pooled_free"] if "calocc" in variant else cal["table"],
                           prior_logodds=cal["prior_logodds"] if variant.endswith("+prior") else 0.0)
    else:
        core = None
    core = core or {False: FusionCore, "locaware": LocAwareCore, "register": RegisterCore, "coloc": CoopLocCore,
            "coloc+locaware": CoopLocAwareCore, "register+soft": _register_soft}[locaware](
        cfg, static_occluders=world.static)
    delay = int(round(delay_ms / 1000.0 / world.step_s))
    steps = fusion_steps(p, len(world.tables))
    gx0, gy0, gx1, gy1 = world.spec.extent
    counts = np.full((len(steps), len(COUNT_KEYS)), -1, dtype=np.int64)
    snap = None
    step_ns = int(round(world.step_s * 1e9))
    for j, k in enumerate(steps):
        src = k - delay
        if src < 0:
            continue
        # agents off the fusion grid (AOI box + sensor range) cannot see any AOI cell: the
        # fusion region ignores them (as a regional live server would); this also avoids
        # compute_view's off-grid window (r0 beyond the grid), see docs/evaluation.md
        agents = [views[src][s] for s in mem if s in views[src] and world.present[s][k]
                  and gx0 <= views[src][s].x < gx1 and gy0 <= views[src][s].y < gy1]
        if not agents:
            continue
        out = core.step((k + 1) * step_ns, agents)
        prob = out.probability[world.crop]
        seen = out.joint_fov[world.crop]
        truth = world.truth[k]
        aoi = world.aoi
        region = seen & aoi
        occ = (prob > 0.5) & region
        free = (prob < 0.5) & region
        counts[j] = (
            int(np.count_nonzero(aoi)), int(np.count_nonzero(region)),
            int(np.count_nonzero(region & (prob == 0.5))),
            int(np.count_nonzero(occ & truth)), int(np.count_nonzero(occ & ~truth)),
            int(np.count_nonzero(free & truth)), int(np.count_nonzero(free & ~truth)),
        )
        if snap_step is not None and k == snap_step:
            unc = np.abs(prob.astype(np.float32) - 0.5)
            snap = {"prob": prob.copy(), "truth": truth.copy(), "seen": seen.copy(), "aoi": aoi.copy(),
                    "uncertainty": (1.0 - 2.0 * unc), "t_s": (k + 1) * world.step_s,
                    "poses": out.poses.copy(), "stations": list(out.station_ids)}
    return task, counts, snap


def _init_worker() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("CP_FUSION_THREADS", "1")  # one core per worker: the workers are the parallelism
    try:
        import cv2

        cv2.setNumThreads(1)
    except Exception:
        pass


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
        sys.stderr.write(f"\r{self.label} [{bar}] {self.n}/{self.total} {el:5.0f}s"
                         + (f" eta {eta:4.0f}s" if math.isfinite(eta) else "") + " ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


# ---------------------------------------------------------------------------------- driver
def run_evaluation(p: EvalParams, world: World | None = None, views: list[dict] | None = None) -> dict:
    """Run every (variant, ego, configuration, noise) evaluation; return the results dict."""
    global _WORLD, _PARAMS
    t0 = time.monotonic()
    if world is None:
        world = simulate(p)
    t_sim = time.monotonic() - t0
    _WORLD, _PARAMS = world, p
    if not world.stations:
        raise RuntimeError("no connected vehicles in the run: check --connected / the scenario")
    egos = [s for s in world.stations if world.in_region[s].any()]
    # sensing, once per (noise, misbehaviour)
    t1 = time.monotonic()
    need = sorted({(float(n), variant_setup(v)[2]) for v in p.variants for n in p.noises})
    if views is not None:  # given (a recorded log): one noise level, as recorded
        _VIEWS.clear()
        _VIEWS.update({(float(n), False): views for n in p.noises})
    else:
        _VIEWS.clear()
        for key in need:
            _VIEWS[key] = sense(world, p, *key)
    t_sense = time.monotonic() - t1
    t_cal = time.monotonic()
    _CALSOFT.clear()
    cal_keys = sorted({_calsoft_key(v, n) for v in p.variants for n in p.noises if variant_setup(v)[3] == "calsoft"})
    if cal_keys:
        q = EvalParams(**{**p.__dict__, "seed": p.seed + CALIB_SEED_OFFSET,
                          "duration_s": min(CALIB_DURATION_S, p.duration_s * 2)})
        global _CAL
        _CAL = (simulate(q), q)
        # in forked workers (one per key): cv2 in this process would start threads, and the
        # fusion pool below refuses to fork a multi-threaded process
        for key, d in _imap(_calibrate_task, cal_keys, max(1, p.jobs), always_fork=True):
            _CALSOFT[key] = d
        _CAL = None
    t_cal = time.monotonic() - t_cal
    steps = fusion_steps(p, len(world.tables))
    # snapshot: first ego, middle of its presence, first noise level, baseline
    snap_steps = {}
    if p.snapshot and egos:
        pres = [k for k in steps if world.in_region[egos[0]][k]]
        if pres:
            snap_steps = {c: pres[len(pres) // 2] for c in p.configs}
    # unique fusion runs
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
    # a run with a snapshot makes the same-run without one redundant
    snap_runs = {(t[0], t[1], t[2]) for t in tasks if t[3] is not None}
    task_list = [t for t in tasks if t[3] is not None or (t[0], t[1], t[2]) not in snap_runs]
    task_list.sort(key=lambda t: -len(t[2]))  # biggest first: better load balance
    results: dict[tuple, np.ndarray] = {}
    snaps: dict[str, dict] = {}
    bar = Progress(len(task_list), "cp-eval fusion runs", p.progress)
    t2 = time.monotonic()
    for task, counts, snap in _imap(fuse_run, task_list, p.jobs):
        results[(task[0], task[1], task[2])] = counts
        if snap is not None:
            snaps[snap_cfg[task]] = snap
        bar.update()
    bar.close()
    t_fuse = time.monotonic() - t2
    # aggregation
    times = np.array([(k + 1) * world.step_s for k in steps])
    scored = times >= p.warmup_s
    per_eval = []
    for v, n, e, c, mem in evals:
        counts = results[(v, n, mem)]
        sel = np.array([world.in_region[e][k] for k in steps]) & scored & (counts[:, 0] >= 0)
        m: dict[str, list[float]] = {name: [] for name in METRICS + ("unknown",)}
        for row in counts[sel]:
            fm = metrics_from_counts(dict(zip(COUNT_KEYS, (int(x) for x in row))))
            for name in m:
                m[name].append(fm[name])
        agg = {name: auc(times[sel], np.array(vals)) for name, vals in m.items()}
        per_eval.append({"variant": v, "noise": n, "ego": e, "config": c, "members": list(mem),
                         "presence_s": float(sel.sum() * p.fusion_every * world.step_s),
                         "frames": int(sel.sum()), **agg,
                         "_series": {"t": times[sel].tolist(), "fov": m["fov"]}})
    tables = {}
    for v in p.variants:
        tab: dict = {}
        for c in p.configs:
            tab[c] = {}
            for n in p.noises:
                rows = [r for r in per_eval if r["variant"] == v and r["config"] == c and r["noise"] == n]
                tab[c][f"{n:g}"] = {name: _nanmean([r[name] for r in rows]) for name in METRICS + ("unknown",)}
        tables[v] = tab
    wall = time.monotonic() - t0
    res = {
        "evaluations": sum(1 for r in per_eval if r["variant"] == p.variants[0]),
        "evaluations_total": len(per_eval),
        "fusion_runs": len(task_list),
        "table": tables[p.variants[0]],
        "variants": {v: {"description": VARIANTS[v], "table": tables[v]} for v in p.variants},
        "per_evaluation": [{k: val for k, val in r.items() if k != "_series"} for r in per_eval],
        "params": {
            "sumocfg": str(p.sumocfg), "seed": p.seed, "duration_s": p.duration_s, "noises": list(p.noises),
            "configs": list(p.configs), "fusion_hz": 1.0 / (p.fusion_every * p.step_length),
            "sensor_model": list(p.sensor_model) if p.sensor_model else "core default (0.9, 0.1)",
            "warmup_s": p.warmup_s, "resolution_m": p.resolution, "region": world.region.to_dict(),
            "aoi_cells": int(world.aoi.sum()), "sensor": p.sensor.model_dump(),
            "stations": world.stations, "egos": egos,
            "cp3_partners": {str(e): cp3_partners(world, e) for e in egos},
            "misbehaving_station": misbehaving_station(world), "misbehave_bias_m": list(p.misbehave_bias),
            "soft_calibration": [{"overrides": dict(key[0]), "noise": key[1],
                                  **{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}}
                                 for key, d in _CALSOFT.items()],
        },
        "timing_s": {"simulate": t_sim, "sense": t_sense, "soft_calibration": t_cal, "fuse": t_fuse, "total": wall},
    }
    res["_series"] = [r for r in per_eval if r["variant"] == p.variants[0]]
    res["_snapshots"] = snaps
    return res


def _nanmean(xs) -> float:
    a = np.array([x for x in xs if x is not None], dtype=float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if len(a) else float("nan")


# ---------------------------------------------------------------------------------- calibration
def calibrate_sensor_model(p: EvalParams, seed_offset: int = 1000, duration_s: float = 60.0,
                           every: int = 5) -> dict:
    """Measure the virtual sensor's forward model (the paper's "known individual perception
    model") on a *separate* calibration run (seed + ``seed_offset``, noise 0): over the AOI
    cells each agent labels, P(M=1|A=1) = occupied labels on truly occupied cells / truly
    occupied labelled cells, P(M=1|A=0) likewise on free cells. Each agent's labels come from
    the core's ``compute_view`` at its reported pose with its perceived objects, exactly as
    in fusion step 2."""
    from cp_fusion_server.core import compute_view

    q = EvalParams(**{**p.__dict__, "seed": p.seed + seed_offset, "duration_s": min(duration_s, p.duration_s * 2)})
    world = simulate(q)
    views = sense(world, q, 0.0)
    n = np.zeros((2, 2), dtype=np.int64)  # [truth, label_occ]
    for k in fusion_steps(q, len(world.tables))[::every]:
        truth = world.truth[k]
        for s, a in views[k].items():
            v = compute_view(world.spec, s, np.array([a.x, a.y, a.yaw]), a.sensor_list(),
                             np.asarray(a.objects)[:, [0, 1, 4, 5, 6]], ego_size=(a.length, a.width),
                             static=world.static)
            lab = v.full_labels(world.spec)[world.crop]
            vis = (lab > 0) & world.aoi
            occ = lab == 2
            n[1, 1] += np.count_nonzero(vis & occ & truth)
            n[1, 0] += np.count_nonzero(vis & ~occ & truth)
            n[0, 1] += np.count_nonzero(vis & occ & ~truth)
            n[0, 0] += np.count_nonzero(vis & ~occ & ~truth)
    p11 = n[1, 1] / max(n[1].sum(), 1)
    p10 = n[0, 1] / max(n[0].sum(), 1)
    clip = lambda x: float(min(max(x, 1e-3), 1 - 1e-3))  # noqa: E731
    return {"p_m1_given_a1": clip(p11), "p_m1_given_a0": clip(p10), "seed": q.seed,
            "duration_s": q.duration_s, "cells": n.tolist()}


CALIB_SEED_OFFSET = 1000
CALIB_DURATION_S = 60.0


_CAL: tuple[World, EvalParams] | None = None


def _calibrate_task(key: tuple) -> tuple:
    assert _CAL is not None  # set before the pool is started
    world, q = _CAL
    return key, calibrate_soft_model(world, q, key[1], dict(key[0]))


def _calsoft_key(variant: str, noise: float) -> tuple:
    """Calibrated soft models are shared by variants with the same localization overrides."""
    over = variant_setup(variant)[0]
    return (tuple(sorted(over.items())), float(noise))


def calibrate_soft_model(world: World, p: EvalParams, noise: float, overrides: dict) -> dict:
    """Measure the soft-evidence model of ``CalSoftCore`` on a calibration run (``world``: its
    own SUMO run, seed + 1000, never the evaluated one) at localization noise ``noise``: all
    connected agents are fused with the same core configuration as the variant (so the same
    localization and the same particle-filter σ), and over every AOI cell each agent labels we
    count (bin of ``soft_bins``, truth). Returns the counts and the per-bin log-likelihood
    ratio."""
    views = sense(world, p, noise)
    over = dict(overrides)
    if p.sensor_model is not None:
        over = {"sensor_model": SensorModel(p_m1_given_a1=p.sensor_model[0], p_m1_given_a0=p.sensor_model[1]), **over}
    core = FusionCore(FusionConfig(grid=world.spec, seed=p.seed, **over), static_occluders=world.static)
    from .locaware import N_BINS

    n1 = np.zeros(N_BINS, dtype=np.int64)
    n0 = np.zeros(N_BINS, dtype=np.int64)
    gx0, gy0, gx1, gy1 = world.spec.extent
    step_ns = int(round(world.step_s * 1e9))
    res = world.spec.resolution
    full = np.empty(world.spec.shape, dtype=np.int16)
    for k in fusion_steps(p, len(world.tables)):
        agents = [a for a in views[k].values() if gx0 <= a.x < gx1 and gy0 <= a.y < gy1]
        if not agents:
            continue
        out = core.step((k + 1) * step_ns, agents)
        if (k + 1) * world.step_s < p.warmup_s:
            continue
        truth = world.truth[k]
        for i, v in enumerate(out.views):
            if v.labels.size == 0:
                continue
            full.fill(-1)
            full[v.window] = soft_bins(v.labels, _pf_sigma(out.covariances[i]) / res)
            b = full[world.crop]
            sel = (b >= 0) & world.aoi
            n1 += np.bincount(b[sel & truth], minlength=N_BINS)
            n0 += np.bincount(b[sel & ~truth], minlength=N_BINS)
    return {"seed": p.seed, "duration_s": p.duration_s, "n_occ": n1, "n_free": n0,
            "table": calibrated_table(n1, n0), "table_pooled_free": calibrated_table(n1, n0, pool_free=True),
            "prior_logodds": float(np.log(max(n1.sum(), 1) / max(n0.sum(), 1)))}


def _imap(func, items: list, jobs: int, always_fork: bool = False):
    """``func`` over ``items``, unordered, in forked workers (they inherit the cached world
    tables) when that is safe, else in this process.

    fork() copies only the calling thread: a lock held by another thread at that moment
    (Zenoh's runtime, a logging handler, OpenCV's pool) stays locked forever in the child and
    the pool hangs (seen when the evaluation ran in a process that had used the bus). So a
    process with other OS threads runs the work here, and says so.
    ``always_fork``: fork even for one job, to keep the work's own threads out of this process.
    """
    others = _other_os_threads()
    if others:
        if jobs > 1 or always_fork:
            print(f"cp-eval: this process runs {others} other OS threads; working in-process instead of "
                  "forking workers (run cp-eval in its own process for --jobs)", file=sys.stderr)
        yield from map(func, items)
        return
    if (jobs > 1 and len(items) > 1) or always_fork:
        ctx = mp.get_context("fork")
        with ctx.Pool(max(1, min(jobs, len(items))), initializer=_init_worker) as pool:
            yield from pool.imap_unordered(func, items)
        return
    yield from map(func, items)


def _other_os_threads() -> int:
    """OS threads of this process besides the calling one (Rust and C threads included)."""
    try:
        return max(0, len(os.listdir("/proc/self/task")) - 1)
    except OSError:
        return 0
