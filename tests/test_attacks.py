"""The misbehaviour library: each seeded attack turns an honest view into what it documents,
and cp-agent mounts it on the bus (a Sybil agent really publishes as invented stations)."""

from __future__ import annotations

import math
import time

import pytest
from conftest import console
from helpers import samples

from cp_schemas import attacks, keys, models


def _view() -> models.AgentView:
    return samples.view(3).model_copy(update={"time_ns": 10**18})


def test_position_attacks_move_only_the_ego():
    v = _view()
    assert attacks.parse("constant:5,6", 1).apply(v)[0].ego.x == 5.0
    off = attacks.parse("offset:4,-1", 1).apply(v)[0]
    assert (off.ego.x, off.ego.y) == (v.ego.x + 4, v.ego.y - 1) and off.objects == v.objects
    a, same, other = (attacks.parse("random:20", s) for s in (7, 7, 8))
    r = [a.apply(v)[0].ego for _ in range(20)]
    assert all(math.hypot(e.x - v.ego.x, e.y - v.ego.y) <= 20 for e in r) and len({e.x for e in r}) == 20
    assert [e.x for e in r] == [same.apply(v)[0].ego.x for _ in range(20)]  # seeded: reproducible
    assert r[0].x != other.apply(v)[0].ego.x


def test_object_attacks_add_a_ghost_or_erase_what_is_seen():
    v = _view()
    g = attacks.parse("ghost:10", 1).apply(v)[0]
    ghost = g.objects[-1]
    assert len(g.objects) == len(v.objects) + 1
    assert math.hypot(ghost.x - v.ego.x, ghost.y - v.ego.y) == pytest.approx(10.0)
    assert attacks.parse("erase", 1).apply(v)[0].objects == []
    half = attacks.parse("erase:0.5", 1).apply(v)[0].objects
    assert 0 < len(half) < len(v.objects)


def test_time_attacks_replay_or_shift_stamps():
    a = attacks.parse("replay:2", 1)
    views = [
        _view().model_copy(
            update={"time_ns": 10**18 + i * 10**8, "ego": _view().ego.model_copy(update={"x": float(i)})}
        )
        for i in range(40)
    ]
    out = [a.apply(v)[0] for v in views]
    assert out[-1].time_ns == views[-1].time_ns and out[-1].ego.x == 19.0  # 2 s old content, stamped now
    assert attacks.parse("future", 1).apply(_view())[0].time_ns == 10**18 + 3600 * 10**9
    assert attacks.parse("skew:300", 1).apply(_view())[0].time_ns == 10**18 + 300 * 10**6


def test_sybil_invents_stations_claiming_empty_views():
    out = attacks.parse("sybil:3", 1).apply(_view())
    assert [v.station_id for v in out] == [3] + [attacks.sybil_id(3, k) for k in range(3)]
    assert all(v.objects == [] for v in out[1:]) and out[0] == _view()


@pytest.mark.parametrize("spec", ["nope", "offset:1", "ghost:x", "future:nan"])
def test_bad_attack_specs_are_refused(spec):
    with pytest.raises(ValueError):
        attacks.parse(spec, 1)


def test_cp_agent_mounts_a_sybil_attack_on_the_bus(bus, router, procs, tmp_path):
    scen = "attack"
    trace = tmp_path / "t.ndjson"
    now = time.time_ns()
    trace.write_text(
        "".join(
            samples.view(4).model_copy(update={"time_ns": now + i * 10**8}).model_dump_json() + "\n" for i in range(30)
        )
    )
    inbox = bus.subscribe(keys.all_of(scen, "cpm"), maxsize=1000)
    watch = bus.watch_alive(scen, role="agent")
    time.sleep(0.3)
    p = procs.start(
        console("cp-agent"),
        "--scenario",
        scen,
        "--station-id",
        "4",
        "--source",
        "replay-file",
        str(trace),
        "--attack",
        "sybil:2",
        "--connect",
        router,
        "--mode",
        "client",
        name="sybil",
    )
    seen: set[int] = set()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and len(seen) < 3:
        r = inbox.get(timeout=0.2)
        if r is not None and r.ok:
            seen.add(r.msg.header.station_id)
    assert seen == {4, attacks.sybil_id(4, 0), attacks.sybil_id(4, 1)}, (seen, procs.output(p)[-2000:])
    want = {str(attacks.sybil_id(4, 0)), str(attacks.sybil_id(4, 1))}
    deadline = time.monotonic() + 5  # each invented station's token, declared with its first CPM
    while not want <= watch.alive_idents("agent") and time.monotonic() < deadline:
        time.sleep(0.1)
    assert want <= watch.alive_idents("agent")
    assert "MISBEHAVING on purpose: attack sybil" in procs.output(p)
