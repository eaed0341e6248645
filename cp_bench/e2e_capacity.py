"""What a ``cp-bench e2e`` case asks of the CPU, measured without the case's contention.

In a saturated case every process waits for the CPU, so the shards' measured CPU per agent is
inflated and the ages measure the machine. This probe rebuilds each shard's work exactly as the
case sends it (the same agents, parked cars and zone routing, ``cp_bench.e2e_agents``), and runs one
shard's intake and fusion step in this process, alone: CPU milliseconds per step for the agents
the shard is sent, hence the cores the shards need to fuse every CPM at the agents' rate.
"""

from __future__ import annotations

import time

import numpy as np

from cp_fusion_server import adapters
from cp_fusion_server.config import ServerConfig
from cp_fusion_server.core import FusionCore
from cp_schemas import codec, keys, models
from cp_schemas.geometry import tiles

from .e2e_agents import SENSOR_RANGE_M, ZONE_M, Agent, make_agents, pose_on_circle, publisher_split

STAGES = ("localize", "fov", "fuse", "reliability")  # the core's timing keys that cost (track is ~0)
OVERLAP_M = SENSOR_RANGE_M + 2.0  # the sensor range plus the localisation's slack


def shard_tiles(extent: tiles.Tile, shards: int) -> list[tiles.Tile]:
    """The tiles of ``shards`` servers: halves (2) or quadrants (4) of the map."""
    nx, ny = {1: (1, 1), 2: (2, 1), 4: (2, 2)}.get(shards, (shards, 1))
    return tiles.split(extent, nx, ny)


def shard_agents(n_agents: int, tile: tiles.Tile, extent: tiles.Tile, seed: int) -> list[Agent]:
    """The agents whose zone (at their first position) the shard of ``tile`` hears, as the
    case's two publisher processes make them."""
    near = set(tiles.zones_near(tile, OVERLAP_M, ZONE_M))
    out = []
    for first, n in publisher_split(n_agents):
        for a in make_agents(list(range(first, first + n)), extent, seed + first) if n else []:
            pose = pose_on_circle(a.home, 0.0)
            if keys.zone_of(pose["x"], pose["y"], ZONE_M) in near:
                out.append(a)
    return out


def step_cost(
    n_agents: int, n_shards: int, map_m: float, resolution: float, seed: int = 1, hz: float = 10.0, steps: int = 6
) -> dict[str, float]:
    """Shard 0's CPU per period, alone on a core: decoding its agents' CPMs and one fusion step
    (``cp-fusion``'s defaults on its tile), the median over ``steps`` periods after two warm-ups."""
    extent = (0.0, 0.0, map_m, map_m)
    tile = shard_tiles(extent, n_shards)[0]
    region = {"tile": tile, "overlap_m": OVERLAP_M, "zone_m": ZONE_M, "resolution": resolution}
    cfg = ServerConfig.model_validate({"scenario": "e2e", "region": region})
    core = FusionCore(cfg.fusion_config())
    agents = shard_agents(n_agents, tile, extent, seed)
    cpu, stages = [], []
    for k in range(steps + 2):
        now = time.time_ns()
        payloads = [codec.encode(a.cpm(k / hz, now, k)) for a in agents]  # as their senders make them
        c0 = time.process_time()
        t_decode = time.perf_counter()
        cpms = [codec.decode(models.CPM, p) for p in payloads]
        t_decode = time.perf_counter() - t_decode
        out = core.step(now, [adapters.agent_input(c, c.sensors) for c in cpms])
        if k >= 2:
            cpu.append(time.process_time() - c0)
            stages.append({"intake": t_decode} | {s: out.timing[s] for s in STAGES})
    ms = 1e3 * float(np.median(cpu))
    return {
        "probe_agents": len(agents),
        "probe_step_cpu_ms": ms,
        "probe_cores_per_shard": ms * hz / 1e3,
    } | {f"probe_{s}_ms": 1e3 * float(np.median([t[s] for t in stages])) for s in ("intake",) + STAGES}
