"""cp-sim end to end on a real Zenoh router: clock, ground truth and six views on the bus."""

import time

import pytest
from conftest import console

from cp_schemas import keys, models


def collect(inbox, until_s, stop=None):
    out = []
    deadline = time.monotonic() + until_s
    while time.monotonic() < deadline:
        r = inbox.get(timeout=0.1)
        if r is not None:
            out.append(r)
        elif stop is not None and stop():
            break
    return out


def test_cp_sim_publishes_truth_clock_views(procs, router, bus, tmp_path):
    views = bus.subscribe(keys.all_of("simtest", "view"))
    truth = bus.subscribe(keys.truth("simtest"))
    clock = bus.subscribe(keys.clock("simtest"))
    time.sleep(0.3)
    p = procs.start(
        console("cp-sim"),
        "--scenario",
        "simtest",
        "--sumocfg",
        "scenarios/roundabout/roundabout.sumocfg",
        "--mode",
        "client",
        "--connect",
        router,
        "--duration",
        "12",
        "--loc-noise",
        "1.0",
        "--step-delay-ms",
        "1",
        "--progress-every",
        "1",
        "--summary-json",
        str(tmp_path / "s.json"),
        name="sim",
    )
    got = collect(views, 40, stop=lambda: p.poll() is not None)
    assert p.wait(timeout=30) == 0, procs.output(p)
    got_t = truth.drain()
    got_c = clock.drain()
    assert all(r.ok for r in got), [r.rejected for r in got if not r.ok][:3]
    stations = {r.msg.station_id for r in got}
    assert stations == {1, 2, 3, 4, 5, 6}
    assert {keys.parse(r.key).station_id for r in got} == stations
    v = [r.msg for r in got if r.msg.station_id == 1]
    assert all(isinstance(x, models.AgentView) for x in v)
    assert v[-1].ego.x_std == 1.0 and v[-1].sensors[0].fov_deg == 360.0
    assert sum(len(x.objects) for x in v) > 0
    assert len(got_t) > 50 and all(r.ok for r in got_t)
    gt = got_t[-1].msg
    assert len(gt.occluders) == 5 and sum(x.connected for x in gt.vehicles) == 6
    steps = [r.msg.step for r in got_c]
    assert steps == sorted(steps) and steps[-1] == 120
    assert "done: 120 steps" in procs.output(p)
    import json

    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["steps"] == 120 and summary["stations"]["cv6"] == 6
    assert 0.9 * summary["sent"]["views"] <= len(got) <= summary["sent"]["views"]


def test_cp_sim_realtime_pacing(procs, router, bus):
    clock = bus.subscribe(keys.clock("rt"))
    time.sleep(0.3)
    p = procs.start(
        console("cp-sim"),
        "--scenario",
        "rt",
        "--sumocfg",
        "scenarios/roundabout/roundabout.sumocfg",
        "--mode",
        "client",
        "--connect",
        router,
        "--duration",
        "6",
        "--pace",
        "realtime",
        "--rt-factor",
        "4",
        "--view-every",
        "5",
        name="simrt",
    )
    assert p.wait(timeout=30) == 0, procs.output(p)
    msgs = [r.msg for r in clock.drain()]
    assert len(msgs) >= 55
    span_wall = (msgs[-1].wall_time_ns - msgs[0].wall_time_ns) / 1e9
    span_sim = (msgs[-1].time_ns - msgs[0].time_ns) / 1e9
    assert span_wall == pytest.approx(span_sim / 4.0, abs=0.25)
    assert msgs[-1].pace == "realtime" and msgs[-1].rt_factor == 4.0


def test_cp_sim_any_sumocfg_with_count(procs, router, bus, tmp_path):
    """--sumocfg with a scenario of our own (no polygons), connected vehicles by count."""
    import subprocess

    import sumolib

    (tmp_path / "a.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/><node id="b" x="400" y="0"/></nodes>')
    (tmp_path / "a.edg.xml").write_text('<edges><edge id="e" from="a" to="b" numLanes="2" speed="14"/></edges>')
    subprocess.run(
        [
            sumolib.checkBinary("netconvert"),
            "-n",
            "a.nod.xml",
            "-e",
            "a.edg.xml",
            "-o",
            "a.net.xml",
            "--no-warnings",
            "true",
        ],
        check=True,
        capture_output=True,
        cwd=tmp_path,
    )
    (tmp_path / "a.rou.xml").write_text(
        '<routes><flow id="f" from="e" to="e" begin="0" end="100" period="1" departLane="free"/></routes>'
    )
    (tmp_path / "a.sumocfg").write_text(
        '<configuration><input><net-file value="a.net.xml"/><route-files value="a.rou.xml"/></input></configuration>'
    )
    views = bus.subscribe(keys.all_of("custom", "view"))
    truth = bus.subscribe(keys.truth("custom"))
    time.sleep(0.3)
    p = procs.start(
        console("cp-sim"),
        "--scenario",
        "custom",
        "--sumocfg",
        str(tmp_path / "a.sumocfg"),
        "--connected",
        "count:3",
        "--seed",
        "2",
        "--mode",
        "client",
        "--connect",
        router,
        "--duration",
        "15",
        "--step-delay-ms",
        "1",
        name="simc",
    )
    assert p.wait(timeout=30) == 0, procs.output(p)
    time.sleep(0.3)
    got = [r.msg for r in views.drain()]
    assert {m.station_id for m in got} == {1, 2, 3}
    gt = [r.msg for r in truth.drain()][-1]
    assert gt.occluders == [] and sum(v.connected for v in gt.vehicles) == 3


def test_cp_sim_lockstep_sync_agents_keep_up(procs, router, bus):
    """--sync-agents: as fast as possible, yet every view step yields a CPM from each agent."""
    cpms = bus.subscribe(keys.all_of("sync", "cpm"))
    for sid in (1, 2):
        procs.start(
            console("cp-agent"),
            "--scenario",
            "sync",
            "--mode",
            "client",
            "--connect",
            router,
            "--station-id",
            str(sid),
            "--source",
            "sim",
            name=f"agent{sid}",
        )
    time.sleep(0.3)
    p = procs.start(
        console("cp-sim"),
        "--scenario",
        "sync",
        "--sumocfg",
        "scenarios/roundabout/roundabout.sumocfg",
        "--mode",
        "client",
        "--connect",
        router,
        "--duration",
        "10",
        "--wait-agents",
        "2",
        "--sync-agents",
        name="simsync",
    )
    assert p.wait(timeout=60) == 0, procs.output(p)
    time.sleep(0.5)
    got = [r.msg for r in cpms.drain() if r.ok]
    gen = {sid: sorted({m.header.generation_time_ns for m in got if m.header.station_id == sid}) for sid in (1, 2)}
    assert len(gen[1]) == 100  # cv1 from t=0.1 s: one CPM per 0.1 s step
    assert len(gen[2]) >= 85  # cv2 departs at 1 s
    assert "0 timeouts" in procs.output(p)


def test_cp_sim_sync_survives_a_killed_agent(procs, router, bus):
    """An agent process killed mid-run: cp-sim notices it leave (liveliness) and goes on."""
    views = bus.subscribe(keys.view("killsync", 1))
    agents = {
        sid: procs.start(
            console("cp-agent"),
            "--scenario",
            "killsync",
            "--mode",
            "client",
            "--connect",
            router,
            "--station-id",
            str(sid),
            "--source",
            "sim",
            name=f"agent{sid}",
        )
        for sid in (1, 2)
    }
    p = procs.start(
        console("cp-sim"),
        "--scenario",
        "killsync",
        "--sumocfg",
        "scenarios/roundabout/roundabout.sumocfg",
        "--mode",
        "client",
        "--connect",
        router,
        "--duration",
        "30",
        "--wait-agents",
        "2",
        "--step-delay-ms",
        "5",
        "--sync-agents",
        "--sync-timeout-ms",
        "300",
        "--station-config",
        '2={"fov_deg": 90}',
        name="simkill",
    )
    deadline = time.monotonic() + 30
    n = 0
    while n < 50 and time.monotonic() < deadline:  # run a while in lock-step with both
        n += views.get(timeout=0.2) is not None
    assert n >= 50, procs.output(p)
    agents[1].kill()
    assert p.wait(timeout=60) == 0, procs.output(p)
    out = procs.output(p)
    assert "done: 300 steps" in out
    timeouts = int(out.split(" timeouts")[0].rsplit(" ", 1)[1])
    assert timeouts <= 10, out  # a killed process is noticed at once (TCP close) or after the 1 s lease
    assert agents[2].poll() is None
