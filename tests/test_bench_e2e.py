"""``cp-bench e2e`` on a small case: the figures it prints come from a real router, agents and
shards, and its capacity probe rebuilds exactly the work a shard is sent."""

from __future__ import annotations

import json
import math
import subprocess

import numpy as np
from conftest import ROOT, console

from cp_bench.e2e_agents import (
    RADIUS_M,
    SPEED_MPS,
    ZONE_M,
    make_agents,
    pose_on_circle,
    publisher_split,
)
from cp_bench.e2e_capacity import OVERLAP_M, shard_agents, shard_tiles
from cp_schemas import keys
from cp_schemas.geometry import tiles


def test_small_case_runs_and_the_capacity_probe_is_sent_what_shard0_fuses(tmp_path):
    out = tmp_path / "e2e.json"
    run = subprocess.run(
        [
            console("cp-bench"),
            "e2e",
            "--agents",
            "24",
            "--shards",
            "2",
            "--seconds",
            "3",
            "--warmup",
            "1",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=240,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    (case,) = json.loads(out.read_text())
    assert case["sent"] >= 24 * 10 * 3 and case["grid_hz_per_shard"] > 5
    assert sum(case["dropped"].values()) == 0 and 0 < case["machine_cpu_pct"] < 100 * 2
    assert "capacity, 24 agents / 2 shard(s): shard 0 is sent" in run.stdout
    extent = (0.0, 0.0, 400.0, 400.0)
    tile = shard_tiles(extent, 2)[0]
    probe = {a.station_id for a in shard_agents(24, tile, extent, 1)}
    fused = set(case["stations"]["shard0"])
    assert case["probe_agents"] == len(probe) and 0 < len(probe) < 24 and case["probe_step_cpu_ms"] > 0
    # every agent the probe counts is fused by shard 0; one it does not count was fused only
    # while its circle took it into a zone the shard hears (the probe places agents at the start)
    assert probe <= fused
    near = set(tiles.zones_near(tile, OVERLAP_M, ZONE_M))
    agents = {
        a.station_id: a
        for first, n in publisher_split(24)
        for a in make_agents(list(range(first, first + n)), extent, 1 + first)
    }
    for sid in fused - probe:
        ring = [pose_on_circle(agents[sid].home, t) for t in np.linspace(0.0, 2 * math.pi * RADIUS_M / SPEED_MPS, 64)]
        assert any(keys.zone_of(p["x"], p["y"], ZONE_M) in near for p in ring), sid
