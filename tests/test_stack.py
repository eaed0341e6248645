"""The whole stack as separate OS processes on loopback: real router, real SUMO (cp-sim in
real time), six cp-agent processes, cp-fusion; plus a hostile publisher and a stale agent.

One run (about 30 s) is shared by the tests of this module; each test asserts on one
behaviour a user would notice.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, Procs, console, free_port, wait_port
from helpers import samples

from cp_schemas import grids, keys, models
from cp_schemas.bus import Bus, BusConfig
from cp_schemas.geometry.grid import GridSpec
from cp_schemas.grids import spec_of_grid
from sim_bridge.evaluate.metrics import confusion, metrics_from_counts
from sim_bridge.world.truth import truth_grid, vehicles_from_truth

SCEN = "stack"
DURATION = 26.0
KILL_AT = 14.0  # simulated second at which agent 3 is stopped
HERE = Path(__file__).parent


def _spec(g: models.FoxgloveGrid, rows: int) -> GridSpec:
    spec = spec_of_grid(g)
    assert spec.height == rows
    return spec


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stack")
    procs = Procs(tmp)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs.start(console("cp-router"), "--listen", ep, name="router")
    wait_port(port)
    bus = Bus(BusConfig(mode="client", connect=[ep]))
    inbox = {
        k: bus.subscribe(kx, maxsize=200000)
        for k, kx in {
            "grid": keys.grid(SCEN),
            "truth": keys.truth(SCEN),
            "rel": keys.reliability(SCEN),
            "tgrid": keys.truth_grid(SCEN),
            "cpm": keys.all_of(SCEN, "cpm"),
        }.items()
    }
    common = ["--scenario", SCEN, "--connect", ep, "--mode", "client"]
    fusion = procs.start(
        console("cp-fusion"),
        *common,
        "--static-map",
        "truth",
        "--grid-size",
        "320",
        "--resolution",
        "0.5",
        "--max-age-ms",
        "500",
        name="fusion",
    )
    agents = {
        sid: procs.start(console("cp-agent"), *common, "--station-id", str(sid), "--source", "sim", name=f"agent{sid}")
        for sid in range(1, 7)
    }
    # a stale agent: its CPMs arrive 2.5 s late, far beyond the server's 500 ms age limit (the age
    # is taken on the simulator's clock, which lags the wall clock on a loaded machine: a CPM 900 ms
    # late by the wall was now and then less than 500 ms old by the simulator)
    trace = samples.view_trace(tmp / "stale.ndjson", n=400, station_id=50)
    stale = procs.start(
        console("cp-agent"),
        *common,
        "--station-id",
        "50",
        "--source",
        "replay-file",
        str(trace),
        "--delay-ms",
        "2500",
        name="stale",
    )
    sim = procs.start(
        console("cp-sim"),
        *common,
        "--sumocfg",
        str(ROOT / "scenarios/roundabout/roundabout.sumocfg"),
        "--pace",
        "realtime",
        "--duration",
        str(DURATION),
        "--wait-agents",
        "7",
        "--wait-timeout",
        "60",
        "--seed",
        "7",
        "--loc-noise",
        "0",
        name="sim",
    )
    got: dict[str, list] = {k: [] for k in inbox}
    hostile_sent = 0
    killed_at_wall = None
    env = {"PYTHONPATH": f"{HERE}{os.pathsep}{ROOT}"}
    deadline = time.monotonic() + DURATION + 90
    while sim.poll() is None and time.monotonic() < deadline:
        for k, ib in inbox.items():
            got[k] += [r for r in ib.drain() if r.ok]
        t_sim = got["truth"][-1].msg.time_ns if got["truth"] else None
        if t_sim is not None and killed_at_wall is None:
            t0 = got["truth"][0].msg.time_ns - got["truth"][0].msg.step * 100_000_000
            if (t_sim - t0) / 1e9 >= KILL_AT:
                agents[3].send_signal(signal.SIGTERM)
                killed_at_wall = time.time_ns()
                # and a hostile station sends garbage while the server runs
                hp = procs.start(
                    sys.executable, "-m", "helpers.publish_samples", ep, SCEN, "--only-bad", name="hostile", env=env
                )
                hp.wait(timeout=30)
                hostile_sent = 7
        time.sleep(0.05)
    time.sleep(1.0)
    for k, ib in inbox.items():
        got[k] += [r for r in ib.drain() if r.ok]
    alive = {
        "fusion": fusion.poll() is None,
        **{f"agent{s}": p.poll() is None for s, p in agents.items()},
        "stale": stale.poll() is None,
    }
    result = dict(
        got=got,
        killed_at_ns=killed_at_wall,
        hostile_sent=hostile_sent,
        alive=alive,
        sim_rc=sim.returncode,
        fusion_log=lambda: procs.output(fusion),
        procs=procs,
    )
    yield result
    bus.close()
    procs.stop_all()


def _frames(run):
    """(grid msg, probability, truth msg) pairs matched by stamp, while all agents ran."""
    truth = {r.msg.time_ns: r.msg for r in run["got"]["truth"]}
    tk = np.array(sorted(truth))
    out = []
    for r in run["got"]["grid"][::5]:
        g = r.msg
        if len(g.header.agents) < 6:
            continue
        t = g.header.generation_time_ns
        j = int(np.argmin(np.abs(tk - t)))
        if abs(tk[j] - t) > 60_000_000:
            continue
        out.append((g, grids.array_from_grid(g.grid, "occupancy"), truth[int(tk[j])]))
    return out


def test_stack_ran_to_the_end_and_every_agent_was_fused(run):
    assert run["sim_rc"] == 0
    grids_ = [r.msg for r in run["got"]["grid"]]
    assert len(grids_) > 150
    fused = set().union(*(set(g.header.agents) for g in grids_))
    assert {1, 2, 3, 4, 5, 6} <= fused


def test_ground_truth_grid_on_the_bus_is_the_rasterized_truth(run):
    truth = {r.msg.time_ns: r.msg for r in run["got"]["truth"]}
    tgrids = [r.msg for r in run["got"]["tgrid"]]
    assert len(tgrids) > 100
    checked = 0
    for tg in tgrids[::20]:
        occ = grids.array_from_grid(tg.grid, "occupied")
        expect = truth_grid(vehicles_from_truth(truth[tg.time_ns]), _spec(tg.grid, occ.shape[0]))
        np.testing.assert_array_equal(occ, expect)
        checked += int(occ.sum() > 0)
    assert checked >= 3


def test_fused_grid_matches_ground_truth_where_agents_see(run):
    frames = _frames(run)
    assert len(frames) >= 10
    total = {"aoi": 0, "seen": 0, "unknown": 0, "tp": 0, "fp": 0, "fn": 0, "tn": 0}
    for g, prob, gt in frames:
        spec = _spec(g.grid, prob.shape[0])
        truth = truth_grid(vehicles_from_truth(gt), spec).astype(bool)
        c = confusion(prob, truth, prob != 0.5, np.ones_like(truth))
        for k in total:
            total[k] += c[k]
    m = metrics_from_counts(total)
    assert m["occ_recall"] > 0.7, m
    assert m["occ_precision"] > 0.7, m
    assert m["unocc_precision"] > 0.98, m
    # and cells nobody sees keep the prior exactly
    assert any((prob == 0.5).mean() > 0.3 for _, prob, _ in frames)


def _blocked(a: np.ndarray, b: np.ndarray, polys: list[np.ndarray]) -> bool:
    """Does segment a-b cross any polygon edge?"""

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    for poly in polys:
        p, q = poly, np.roll(poly, -1, axis=0)
        d1 = cross(b - a, p - a)
        d2 = cross(b - a, q - a)
        d3 = cross(q - p, a - p)
        d4 = cross(q - p, b - p)
        if np.any((d1 * d2 < 0) & (d3 * d4 < 0)):
            return True
    return False


def test_vehicle_hidden_from_one_agent_is_reported_by_another_and_fused(run):
    cpms = [r.msg for r in run["got"]["cpm"] if r.msg.header.station_id <= 6]
    by_time: dict[int, dict[int, models.CPM]] = {}
    for c in cpms:
        by_time.setdefault(c.header.generation_time_ns, {})[c.header.station_id] = c
    grid_by_time = {r.msg.header.generation_time_ns: r.msg for r in run["got"]["grid"]}
    gts = {r.msg.time_ns: r.msg for r in run["got"]["truth"]}
    polys = None
    found = 0
    gk = np.array(sorted(grid_by_time))
    for t, per in sorted(by_time.items()):
        gt = gts.get(t)
        if gt is None or len(per) < 2:
            continue
        if polys is None:
            polys = [np.asarray(o.xy(), dtype=float) for o in gt.occluders]
        for v in gt.vehicles:
            if v.connected:
                continue
            vp = np.array([v.x, v.y])
            seen_by = {sid for sid, c in per.items() if any(np.hypot(o.x - v.x, o.y - v.y) < 2.5 for o in c.objects)}
            hidden_from = {
                sid
                for sid, c in per.items()
                if sid not in seen_by
                and np.hypot(c.originating_vehicle.x - v.x, c.originating_vehicle.y - v.y) < 45
                and _blocked(np.array([c.originating_vehicle.x, c.originating_vehicle.y]), vp, polys)
            }
            if not seen_by or not hidden_from:
                continue
            # the first fused grid at or after this moment shows the vehicle occupied
            j = int(np.searchsorted(gk, t))
            if j >= len(gk) or gk[j] - t > 300_000_000:
                continue
            g = grid_by_time[int(gk[j])]
            prob = grids.array_from_grid(g.grid, "occupancy")
            spec = _spec(g.grid, prob.shape[0])
            r, c_ = spec.world_to_cell(v.x, v.y)
            win = prob[max(int(r) - 4, 0) : int(r) + 5, max(int(c_) - 4, 0) : int(c_) + 5]
            if win.size and win.max() > 0.5:
                found += 1
    assert found >= 5, f"only {found} hidden-but-fused vehicle sightings"


def test_stopping_one_agent_leaves_the_others_and_the_server_running(run):
    assert run["killed_at_ns"] is not None
    alive = run["alive"]
    assert alive["fusion"], run["fusion_log"]()
    assert all(alive[f"agent{s}"] for s in (1, 2, 4, 5, 6)), alive
    after = [r.msg for r in run["got"]["grid"] if r.msg.header.generation_time_ns > run["killed_at_ns"] + 3e9]
    assert len(after) > 30, "server stopped publishing after an agent left"
    assert all(3 not in g.header.agents for g in after)
    # each other agent is still fused (on a loaded machine a step now and then misses an agent
    # whose CPM came late, so not in every grid), and all five together again at the end
    share = {s: np.mean([s in g.header.agents for g in after]) for s in (1, 2, 4, 5, 6)}
    assert min(share.values()) > 0.75, share
    assert any({1, 2, 4, 5, 6} <= set(g.header.agents) for g in after[-10:]), [g.header.agents for g in after[-10:]]
    reports = [r.msg for r in run["got"]["rel"] if r.msg.header.generation_time_ns > run["killed_at_ns"] + 3e9]
    assert reports and 3 in reports[-1].inputs.agents_gone


def test_hostile_and_stale_input_is_counted_and_the_server_keeps_serving(run):
    assert run["hostile_sent"] == 7
    last = run["got"]["rel"][-1].msg
    rejected = last.inputs.rejected
    assert sum(rejected.values()) >= 7, rejected
    assert rejected.get("wrong_version:header.protocol_version") == 1
    assert rejected.get("not_finite:originating_vehicle.x") == 1
    # the 2.5 s late agent is never fused, and the server says so: its CPMs are too old on arrival
    assert rejected.get("too_old:header.generation_time_ns", 0) > 50, rejected
    assert all(50 not in r.msg.header.agents for r in run["got"]["grid"])
    assert run["alive"]["fusion"]
