"""The world of one evaluation: the SUMO run, the fusion grid, the area of interest, truth,
presence, and the rules that pick each configuration's agents (ego / cp3 / cp6)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cp_fusion_server.core.evidence import EvidenceTable
from cp_schemas.geometry.grid import GridSpec
from sim_bridge.world.aoi import Region, net_file_of, region_mask, road_surface
from sim_bridge.world.sensors import Occluders, SensorConfig
from sim_bridge.world.truth import TruthFrames, occluder_grid

__all__ = [
    "CONFIGS",
    "EvalParams",
    "World",
    "simulate",
    "build_world",
    "fusion_steps",
    "scored_frames",
    "cp3_partners",
    "members",
    "misbehaving_station",
]

CONFIGS = ("ego", "cp3", "cp6")


@dataclass
class EvalParams:
    sumocfg: Path
    seed: int = 42
    duration_s: float = 120.0
    noises: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5, 2.0)
    configs: tuple[str, ...] = CONFIGS
    variants: tuple[str, ...] = ("baseline",)
    step_length: float = 0.1
    fusion_every: int = 1  # fuse every SUMO step: 10 Hz, the live server's 100 ms period
    warmup_s: float = 5.0  # frames before this are fused (filters settle) but not scored
    resolution: float = 0.5
    region: Region | None = None  # None: the whole network
    sensor: SensorConfig = field(default_factory=SensorConfig)
    connected: str = "type:connected"
    misbehave_bias: tuple[float, float] = (4.0, 0.0)
    sensor_model: tuple[float, float] | None = None  # (P(M=1|A=1), P(M=1|A=0)); None: core default
    occluder_map: str | None = None  # occluder type map: None/default | all | a rules file
    settle_s: float = 0.0  # SUMO runs this long before the first recorded step
    fusion_overrides: dict | None = None  # FusionConfig fields shared by every variant (e.g. a recorded server's)
    evidence_table: EvidenceTable | None = None  # calibrated variants: this table, not a calibration run
    jobs: int = 1
    scored_frames_only: bool = True  # fuse each run up to its last scored frame, count only scored frames
    snapshot: bool = True
    progress: bool = True


@dataclass
class World:
    """Everything a fusion run needs that does not depend on the noise level."""

    step_s: float
    tables: list[np.ndarray]
    occluders: Occluders
    stations: list[int]
    spec: GridSpec  # full fusion GridSpec (AOI bbox + sensor range)
    crop: tuple[slice, slice]  # the AOI bbox inside it
    aoi: np.ndarray  # bool, crop shape
    static: np.ndarray  # bool, full grid
    region: Region
    # step -> bool crop, on demand (computed per frame: a dense grid per step is never held; issue: 19 GB)
    truth: TruthFrames
    present: dict[int, np.ndarray] = field(default_factory=dict)  # station -> bool per step (sim)
    in_region: dict[int, np.ndarray] = field(default_factory=dict)  # station -> bool per step
    pos: dict[int, np.ndarray] = field(default_factory=dict)  # station -> (steps, 2), NaN absent


def simulate(p: EvalParams) -> World:
    """Run SUMO once (libsumo, lock-step) and prepare grids, AOI, truth and presence."""
    from sim_bridge.world.occluder_types import load_type_map
    from sim_bridge.world.region import crop_rows, keep_box
    from sim_bridge.world.sumo_world import SumoWorld

    n_steps = int(round(p.duration_s / p.step_length))
    box = keep_box(p.region, p.sensor.range_m)
    w = SumoWorld(
        p.sumocfg,
        seed=p.seed,
        connected=p.connected,
        step_length=p.step_length,
        occluder_map=load_type_map(p.occluder_map),
        occluder_box=box,
        count_region=p.region,
        read_box=box,
    )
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
        region = Region(
            0, 0, None, (float(xs.min()) - 5, float(ys.min()) - 5, float(xs.max()) + 5, float(ys.max()) + 5)
        )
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
    truth = TruthFrames(tables, spec, crop)
    world = World(p.step_length, tables, occluders, stations, spec, crop, aoi[crop], static, region, truth)
    for s in stations:
        pos = np.full((n_steps, 2), np.nan)
        for k, t in enumerate(tables):
            i = np.flatnonzero(t["station_id"] == s)
            if len(i):
                pos[k] = (t["x"][i[0]], t["y"][i[0]])
        world.pos[s] = pos
        world.present[s] = np.isfinite(pos[:, 0])
        world.in_region[s] = world.present[s] & region.contains(
            np.nan_to_num(pos[:, 0], nan=1e9), np.nan_to_num(pos[:, 1], nan=1e9)
        )
    return world


def fusion_steps(p: EvalParams, n_steps: int) -> list[int]:
    return list(range(p.fusion_every - 1, n_steps, p.fusion_every))


def scored_frames(world: World, p: EvalParams, egos: list[int]) -> tuple[list[int], np.ndarray, dict[int, np.ndarray]]:
    """(fusion steps, their times s, per ego: bool per step, scored = ego in the region after the warm-up)."""
    steps = fusion_steps(p, len(world.tables))
    times = np.array([(k + 1) * world.step_s for k in steps])
    return steps, times, {e: np.array([world.in_region[e][k] for k in steps]) & (times >= p.warmup_s) for e in egos}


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


def misbehaving_station(world: World) -> int:
    """The misbehaving agent of the trust study: the highest station id (documented rule)."""
    return max(world.stations)
