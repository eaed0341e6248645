"""Admission before state, against a real cp-fusion on a real router on loopback: invented
stations, future stamps and strictness tricks are rejected with a counted reason, and fusion
keeps publishing at its period whatever one message (or 1,100) says."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import console
from helpers.hostile import HonestAgent, Outputs, assert_grids_flow, cpm_at, start_fusion

from cp_schemas import codec, grids, keys, models
from cp_schemas.grids import spec_of_grid

HOUR_NS = 3600 * 10**9


def _wait_alive(out: Outputs, sid: int, timeout: float = 10.0) -> None:
    out.wait_report(lambda r: sid in r.header.agents, f"station {sid} never fused", timeout)


def test_1100_invented_stations_neither_stop_nor_slow_fusion(router, bus, procs):
    """Why 1: one CPM each from 1,100 invented ids stopped every later step (RegionHeader.agents
    overflowed); now stations without a liveliness token are rejected before any state."""
    scen = "inv"
    fusion = start_fusion(procs, console, router, scen, "--max-age-ms", "5000")  # a loaded machine is slow
    out = Outputs(bus, scen)
    agent = HonestAgent(bus, scen, 1).start()
    try:
        _wait_alive(out, 1)
        for i in range(1100):
            bus.publish(keys.cpm(scen, 10_000 + i), cpm_at(10_000 + i, 1, time.time_ns()))
        t0, t1 = out.collect(3.0)
    finally:
        agent.stop()
    after = out.grids_between(t0 + 0.5, t1)
    assert fusion.poll() is None, procs.output(fusion)
    assert len(after) >= 15, f"{len(after)} grids in 2.5 s at a 100 ms period"
    during = [(t, g) for t, g in out.grid_msgs if t0 <= t <= t1]
    assert_grids_flow(during)
    assert all(g.header.agents == [1] for g in after)
    health = out.last_health()
    assert health.rejected.get("no_liveliness:header.station_id") == 1100, health.rejected
    assert not health.errors, health.errors
    # no state was kept for them: the server holds and hears only the honest station
    assert health.agents_alive == [1] and all(r.header.agents == [1] for r in out.report_msgs[-10:])


def test_stations_with_tokens_are_capped_and_never_break_the_report(router, bus, procs):
    """Liveliness tokens are cheap too: beyond --max-stations, stations are rejected."""
    scen = "cap"
    fusion = start_fusion(procs, console, router, scen, "--max-stations", "20", "--max-age-ms", "5000")
    out = Outputs(bus, scen)
    tokens = [bus.declare_alive(scen, "agent", 500 + i) for i in range(40)]
    deadline = time.monotonic() + 20  # fusion is up and has seen every token
    while not (out.report_msgs and len(out.report_msgs[-1].inputs.agents_alive) == 40):
        assert time.monotonic() < deadline, procs.output(fusion)[-2000:]
        out.poll()
        time.sleep(0.1)
    for i in range(40):
        bus.publish(keys.cpm(scen, 500 + i), cpm_at(500 + i, 1, time.time_ns()))
    t0, t1 = out.collect(2.0)
    assert fusion.poll() is None, procs.output(fusion)
    assert len(out.grids_between(t0, t1)) >= 10
    assert all(len(g.header.agents) <= 20 for g in out.grids_between(t0, t1))
    health = out.last_health()
    assert health.rejected.get("station_cap:header.station_id") == 20, health.rejected
    for t in tokens:
        t.undeclare()


def test_one_future_stamped_cpm_pins_nothing(router, bus, procs):
    """Why 2: one CPM on cpm/1 stamped now + 1 h became station 1's state, turned its real CPMs
    into out_of_order and fused its phantom at p 0.9. Now it is rejected as future_stamp."""
    scen = "pin"
    fusion = start_fusion(procs, console, router, scen)
    out = Outputs(bus, scen)
    agent = HonestAgent(bus, scen, 1).start()
    try:
        _wait_alive(out, 1)
        phantom = (-10.0, -10.0)
        bus.publish(keys.cpm(scen, 1), cpm_at(1, 10**6, time.time_ns() + HOUR_NS, objects=[phantom]))
        t0, t1 = out.collect(2.0)
    finally:
        agent.stop()
    assert fusion.poll() is None, procs.output(fusion)
    health = out.last_health()
    assert health.rejected.get("future_stamp:header.generation_time_ns") == 1, health.rejected
    assert health.out_of_order == 0
    late = out.grids_between(t0 + 0.5, t1)
    assert len(late) >= 10
    # station 1's real CPMs keep being fused: each grid names a newer one
    used = [g.header.inputs[0].seq for g in late if g.header.inputs]
    assert len(used) == len(late) and used == sorted(used) and used[-1] > used[0] + 5
    g = late[-1]
    prob = grids.array_from_grid(g.grid, "occupancy")
    r, c = spec_of_grid(g.grid).world_to_cell(*phantom)
    assert prob[int(r), int(c)] < 0.5, "the phantom of the future-stamped CPM was fused"
    ages = [a.age_ms for rep in out.report_msgs[-10:] for a in rep.agents]
    assert ages and min(ages) > -500.0, ages  # never an age from the future beyond the skew limit


def test_a_station_whose_cpms_arrive_too_old_is_late_not_silent(router, bus, procs):
    """A flood upstream delayed an honest station's CPMs past --max-age-ms for over 10 s on a
    loaded machine: each was refused as too_old, none counted as a sign of life, and the server
    evicted the station as silent (forgetting its state while its CPMs kept coming). Too-old
    CPMs on a held station's key now keep it; real silence still evicts it."""
    scen = "late"
    fusion = start_fusion(procs, console, router, scen, "--evict-after-s", "2")
    out = Outputs(bus, scen)
    token = bus.declare_alive(scen, "agent", 7)
    seq = 0
    while not (out.report_msgs and 7 in out.report_msgs[-1].header.agents):  # fused once: held
        seq += 1
        bus.publish(keys.cpm(scen, 7), cpm_at(7, seq, time.time_ns()))
        out.collect(0.05)
        assert seq < 400, procs.output(fusion)[-2000:]
    base = out.last_health()
    n_late = 80  # 4 s of CPMs, each stamped 2 s before it is sent (--max-age-ms 500)
    for _ in range(n_late):
        seq += 1
        bus.publish(keys.cpm(scen, 7), cpm_at(7, seq, time.time_ns() - 2 * 10**9))
        out.collect(0.05)
    too_old = "too_old:header.generation_time_ns"
    out.wait_report(
        lambda r: r.inputs.rejected_held.get(too_old, 0) - base.rejected_held.get(too_old, 0) == n_late,
        f"not every late CPM was counted as the held station's too_old: {out.last_health()}",
    )
    assert out.last_health().evicted == 0, out.last_health()
    # silent now (its token stays): evicted after --evict-after-s
    out.wait_report(lambda r: r.inputs.evicted == 1, f"the silent station was never evicted: {out.last_health()}")
    assert fusion.poll() is None and token is not None


def test_a_failed_step_still_publishes_its_health(bus):
    """A step that raises (a bug: no message can cause it) is counted by type and a health-only
    report goes out in its place. The failure is injected: no real part raises on demand."""
    import logging

    from cp_fusion_server.config import ServerConfig
    from cp_fusion_server.server import FusionServer

    scen = "health"
    reports = bus.subscribe(keys.reliability(scen, "main"), maxsize=100)
    server = FusionServer(ServerConfig(scenario=scen, region={"grid_size": 32}), bus, logging.getLogger("t"))

    def broken(*_a, **_k):
        raise RuntimeError("injected")

    server.core.step = broken  # type: ignore[method-assign]
    time.sleep(0.5)
    server.guarded(server.step)
    r = reports.get(timeout=5)
    assert r is not None and r.ok, r
    assert r.msg.inputs.errors == {"step:RuntimeError": 1}
    assert r.msg.agents == []


@pytest.mark.parametrize(
    "payload, reason",
    [
        (b'"x": true', "wrong_type:originating_vehicle.x"),
        (b'"x": "12.5"', "wrong_type:originating_vehicle.x"),
        (b'"x": 12.5, "x": 99.0', "duplicate_key:x"),
    ],
)
def test_strict_json_rejects_coercions_and_duplicate_keys(payload, reason):
    good = cpm_at(7, 1, 1_700_000_000_000_000_000).model_dump_json().encode()
    assert b'"x":12.5' in good
    bad = good.replace(b'"x":12.5', payload, 1)
    with pytest.raises(codec.Rejected) as e:
        codec.decode(models.CPM, bad)
    assert e.value.label == reason


@pytest.mark.parametrize(
    "text, key",
    [
        (b'{"a": 1, "a": 2}', "a"),
        (b'{"a": [{"c": 1}, {"c": 2, "c": 3}]}', "c"),
        (b'{"a:": "x:y", "a:": "z"}', "a:"),  # colons in keys and values
        (b'{"a": "::", "a": "\\u003a\\u003a\\u003a"}', "a"),  # escapes that write colons back
        (None, None),
    ],
)
def test_duplicate_keys_are_found_whatever_the_strings_hold(text, key):
    """The colon-count shortcut never clears a repeated key; clean texts pass either way."""
    if text is None:
        codec.reject_duplicate_keys(b'{"a": "x:\\u003a", "b": {"a": [1, {"c": ":"}]}}')
        return
    with pytest.raises(codec.Rejected) as e:
        codec.reject_duplicate_keys(text)
    assert e.value.label == f"duplicate_key:{key}"


def test_station_id_as_string_is_rejected():
    good = cpm_at(7, 1, 1_700_000_000_000_000_000).model_dump_json().encode()
    with pytest.raises(codec.Rejected) as e:
        codec.decode(models.CPM, good.replace(b'"station_id":7', b'"station_id":"7"'))
    assert e.value.label == "wrong_type:header.station_id"
    assert codec.decode(models.CPM, good).header.station_id == 7  # integers for floats stay fine


def test_real_vehicle_record_a_year_ahead_does_not_block_the_feed(router):
    """Why 2, real vehicle: one record stamped + 1 year blocked the vehicle's feed until restart."""
    from cp_agent.real import RealVehicleAdapter
    from cp_schemas.bus import BusConfig

    with RealVehicleAdapter(BusConfig(mode="client", connect=[router]), 77, scenario="realpin", status_every=0) as car:
        ego = {"x": 1.0, "y": 2.0, "yaw": 0.0, "speed": 0.0}
        assert car.publish(ego, stamp=time.time_ns())
        assert not car.publish(ego, stamp=time.time_ns() + 365 * 24 * HOUR_NS)
        assert not car.publish(ego, stamp=time.time_ns() - 60 * 10**9)  # a minute old: not live
        ok = [car.publish(ego, stamp=time.time_ns()) for _ in range(5) if time.sleep(0.01) is None]
        assert all(ok), car.status()
        assert car.intake.rejects == {"future_stamp": 1, "too_old": 1}
    assert np.isfinite(car.intake.age_ms.p50_max()[0])


@pytest.mark.parametrize(
    "tokens, admit", [(False, "alive"), (True, "ids:1")], ids=["invented-ids", "tokens-but-allow-list"]
)
def test_sybil_stations_cannot_erase_a_real_car(router, bus, procs, tokens, admit):
    """Why 4: five invented stations around a real car claiming free space drove its cell from
    p 0.99 to 0.000 in 1.5 s. Stations without a token (or, with cheap tokens, off the
    allow-list) are never fused, so the car stays occupied."""
    import threading

    scen = f"sybil{int(tokens)}"
    fusion = start_fusion(procs, console, router, scen, "--admit", admit)
    out = Outputs(bus, scen)
    car = (6.0, 4.0)
    honest_stop = threading.Event()

    def honest() -> None:
        seq = 0
        while not honest_stop.wait(0.05):
            seq += 1
            c = cpm_at(1, seq, time.time_ns(), objects=[car])
            c.originating_vehicle.x, c.originating_vehicle.y = 0.0, 0.0
            bus.publish(keys.cpm(scen, 1), c)

    token = bus.declare_alive(scen, "agent", 1)
    sybil_tokens = [bus.declare_alive(scen, "agent", 900 + i) for i in range(5)] if tokens else []
    th = threading.Thread(target=honest, daemon=True)
    th.start()
    try:
        _wait_alive(out, 1)
        t_attack = time.monotonic()
        while time.monotonic() - t_attack < 1.5:
            for i in range(5):  # around the car, 360-degree sensors, nothing seen: "free"
                c = cpm_at(900 + i, int((time.monotonic() - t_attack) * 100), time.time_ns(), objects=[])
                c.originating_vehicle.x = car[0] + 3.0 * np.cos(i * 1.2566)
                c.originating_vehicle.y = car[1] + 3.0 * np.sin(i * 1.2566)
                bus.publish(keys.cpm(scen, 900 + i), c)
            out.poll()
            time.sleep(0.05)
        out.collect(0.3)
    finally:
        honest_stop.set()
        th.join()
    late = out.grids_between(t_attack + 1.0, time.monotonic())
    assert late and fusion.poll() is None
    for g in late:
        assert g.header.agents == [1]
        prob = grids.array_from_grid(g.grid, "occupancy")
        r, c = spec_of_grid(g.grid).world_to_cell(*car)
        assert prob[int(r), int(c)] >= 0.7, prob[int(r), int(c)]
    label = "not_allowed:header.station_id" if tokens else "no_liveliness:header.station_id"
    assert out.last_health().rejected.get(label, 0) >= 50
    for t in [token, *sybil_tokens]:
        t.undeclare()
