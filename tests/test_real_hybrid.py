"""Hybrid mode: real vehicles mirrored into a real SUMO world (RealVehicleMirror), seen by
virtual sensors and listed in ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cp_agent.generation import cpm_from_view
from cp_schemas import models
from sim_bridge.hybrid import RealVehicleMirror
from sim_bridge.world import wire
from sim_bridge.world.sensors import SensorConfig, SensorScene, VirtualSensor
from sim_bridge.world.sumo_world import SumoWorld, scenario_sumocfg

SID = 150


def real_cpm(
    t_ns: int, x: float, y: float, yaw: float, speed: float = 0.0, seq: int = 0, source=models.SourceKind.REAL
) -> models.CPM:
    view = models.AgentView(
        station_id=SID,
        time_ns=t_ns,
        source=source,
        ego=models.OriginatingVehicle(
            x=x, y=y, yaw=yaw, vx=speed * math.cos(yaw), vy=speed * math.sin(yaw), length=4.6, width=1.9
        ),
    )
    return cpm_from_view(view, seq=seq, generation_time_ns=t_ns)


@pytest.fixture
def world():
    w = SumoWorld(scenario_sumocfg("roundabout"), seed=42)
    yield w
    w.close()


def test_real_vehicle_is_mirrored_seen_by_a_virtual_sensor_and_in_ground_truth(world):
    v = world.step(20)
    cv = v[v["id"] == "cv1"][0]
    yaw = float(cv["yaw"])
    # the real vehicle drives 12 m ahead of cv1, 3 m to its left, same heading, 5 m/s
    x0 = float(cv["x"]) + 12 * math.cos(yaw) - 3 * math.sin(yaw)
    y0 = float(cv["y"]) + 12 * math.sin(yaw) + 3 * math.cos(yaw)
    mirror = RealVehicleMirror(world)
    sensor = VirtualSensor(1, SensorConfig(p_detect=1.0, pos_std=0.0), seed=1)
    seen = []
    for k in range(10):
        t_sim = world.time_ns + world.step_ns  # the time the next step reaches
        x, y = x0 + 0.5 * k * math.cos(yaw), y0 + 0.5 * k * math.sin(yaw)
        # a non-real CPM on the same station is ignored
        mirror.update(
            [
                real_cpm(t_sim, x, y, yaw, 5.0, seq=k),
                real_cpm(t_sim + 1, 0.0, 0.0, 0.0, source=models.SourceKind.VIRTUAL),
            ]
        )
        mirror.apply(t_sim)
        v = world.step()
        row = v[v["id"] == "real_150"]
        assert len(row) == 1
        row = row[0]
        assert row["external"] and row["station_id"] == SID
        assert (
            math.hypot(row["x"] - x, row["y"] - y) < 0.02 and abs(math.remainder(row["yaw"] - yaw, 2 * math.pi)) < 1e-3
        )
        i_cv = int(np.flatnonzero(v["id"] == "cv1")[0])
        obs = sensor.observe(SensorScene(v), i_cv, world.occluders, world.time_ns)
        if int(row["uid"]) in obs.object_ids.tolist():
            j = obs.object_ids.tolist().index(int(row["uid"]))
            seen.append(math.hypot(obs.objects[j][0] - x, obs.objects[j][1] - y))
    assert mirror.added == 1 and mirror.moved == 9 and mirror.ignored == 10
    assert len(seen) >= 8 and max(seen) < 0.05, seen
    gt = wire.ground_truth(v, world.time_ns, world.step_count, [])
    mine = [s for s in gt.vehicles if s.vehicle_id == "real_150"]
    assert len(mine) == 1 and mine[0].real and mine[0].station_id == SID and mine[0].connected
    assert sum(s.real for s in gt.vehicles) == 1


def test_pose_is_moved_on_to_sim_time_and_a_silent_vehicle_is_removed(world):
    world.step(5)
    mirror = RealVehicleMirror(world, timeout_s=1.0, max_extrapolate_s=0.5)
    t_sim = world.time_ns + world.step_ns
    mirror.update([real_cpm(t_sim - 200_000_000, 50.0, -5.0, 0.0, speed=10.0)], now_mono=100.0)
    mirror.apply(t_sim, now_mono=100.0)  # 200 ms old: moved on 2 m
    v = world.step()
    row = v[v["id"] == "real_150"][0]
    assert row["x"] == pytest.approx(52.0, abs=0.02) and row["y"] == pytest.approx(-5.0, abs=0.02)
    mirror.apply(world.time_ns + world.step_ns, now_mono=101.5)  # silent for 1.5 s > 1 s
    v = world.step()
    assert "real_150" not in v["id"].tolist() and mirror.removed == 1 and not mirror.mirrored
    mirror.update([real_cpm(world.time_ns + world.step_ns, 40.0, -5.0, 0.0)], now_mono=102.0)
    mirror.apply(world.time_ns + world.step_ns, now_mono=102.0)  # it comes back
    v = world.step()
    assert "real_150_1" in v["id"].tolist() and mirror.added == 2 and mirror.vehicle_id(SID) == "real_150_1"


def test_cp_sim_hybrid_mirrors_a_real_vehicle_into_truth_and_virtual_views(procs, router, bus):
    """cp-sim --pace realtime --hybrid + a real vehicle (Python API) driving the roundabout ring."""
    import time

    from conftest import console

    from cp_agent.real import RealVehicleAdapter
    from cp_agent.real.synth import local_track
    from cp_schemas import keys
    from cp_schemas.bus import BusConfig

    scen, sid = "hybrid", 150
    truth = bus.subscribe(keys.truth(scen), maxsize=10000)
    views = bus.subscribe(keys.all_of(scen, "view"), maxsize=20000)
    cpms = bus.subscribe(keys.all_of(scen, "cpm"), maxsize=20000)
    agents = [
        procs.start(
            console("cp-agent"),
            "--scenario",
            scen,
            "--station-id",
            str(k),
            "--source",
            "sim",
            "--mode",
            "client",
            "--connect",
            router,
            name=f"agent{k}",
        )
        for k in (1, 2)
    ]
    time.sleep(0.3)
    sim = procs.start(
        console("cp-sim"),
        "--scenario",
        scen,
        "--sumocfg",
        "scenarios/roundabout/roundabout.sumocfg",
        "--pace",
        "realtime",
        "--hybrid",
        "--duration",
        "14",
        "--mode",
        "client",
        "--connect",
        router,
        "--progress-every",
        "2",
        name="sim",
    )
    with RealVehicleAdapter(BusConfig(mode="client", connect=[router]), sid, scenario=scen, status_every=0) as car:
        t0 = time.time_ns() + 300_000_000
        recs = local_track(n=120, t0_ns=t0)  # 12 s on the ring, radius 22 m, 8 m/s
        for r in recs:
            time.sleep(max(0.0, (r["stamp"] - time.time_ns()) / 1e9))
            assert car.publish_record(r)
        status = car.status()
        skew = car.intake.skew_ms.p50_max()
    assert skew is not None and abs(skew[0]) < 50, status  # vehicle clock vs the hybrid sim clock
    assert sim.wait(timeout=20) == 0, procs.output(sim)
    gts = [r.msg for r in truth.drain() if r.ok]
    vs = [r.msg for r in views.drain() if r.ok]
    assert gts and vs
    assert abs(gts[-1].time_ns - time.time_ns()) < 3e9, "hybrid clock is not UTC"
    real_pos = {}
    for g in gts:
        mine = [s for s in g.vehicles if s.real]
        if mine:
            assert len(mine) == 1 and mine[0].vehicle_id == f"real_{sid}" and mine[0].station_id == sid
            real_pos[g.time_ns] = (mine[0].x, mine[0].y)
            assert abs(math.hypot(mine[0].x, mine[0].y) - 22.0) < 0.5  # on the ring, as fed
    assert len(real_pos) > 80, (len(real_pos), procs.output(sim)[-3000:])
    assert not any(v.station_id == sid for v in vs), "cp-sim must not make views for a real vehicle"
    seen = 0
    seen_by: set[int] = set()
    for v in vs:
        p = real_pos.get(v.time_ns)
        if p is not None and any(math.hypot(o.x - p[0], o.y - p[1]) < 1.5 for o in v.objects):
            seen += 1
            seen_by.add(v.station_id)
    print(
        f"hybrid: {len(gts)} truth frames, {len(real_pos)} with the mirror, {len(vs)} views, "
        f"{seen} views see it (stations {sorted(seen_by)}); adapter: {status}"
    )
    assert seen >= 10, (seen, status)
    assert "real vehicle 150 mirrored as real_150" in procs.output(sim)
    # virtual agents' CPMs about the real vehicle reach the bus beside the real vehicle's own
    cs = [r.msg for r in cpms.drain() if r.ok]
    assert sum(c.header.station_id == sid and c.source == models.SourceKind.REAL for c in cs) >= 100
    about = [
        c
        for c in cs
        if c.header.station_id in (1, 2)
        and (p := real_pos.get(c.header.generation_time_ns))
        and any(math.hypot(o.x - p[0], o.y - p[1]) < 1.5 for o in c.objects)
    ]
    assert about, [procs.output(a)[-1500:] for a in agents]
    print(
        f"virtual CPMs about the real vehicle: {len(about)} (stations {sorted({c.header.station_id for c in about})})"
    )
