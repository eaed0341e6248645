"""The real-vehicle adapter end to end on a real router: one trace through every input path
(Python API, stdin, UDP, TCP, Zenoh) gives identical CPMs; bad input, a GNSS jump and a
stalled feed are reported, counted and survived."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

from conftest import console, free_port

from cp_agent.generation import cpm_from_view
from cp_agent.real import RealVehicleAdapter, record_to_view, validate_record
from cp_agent.real.inputs import real_key
from cp_agent.real.intake import StampWindow
from cp_agent.real.synth import DEFAULT_ORIGIN, local_track
from cp_schemas import keys, models
from cp_schemas.bus import BusConfig

DATA = Path(__file__).parent / "data"
TRACE = DATA / "real_trace.ndjson"
ORIGIN = f"{DEFAULT_ORIGIN.lat},{DEFAULT_ORIGIN.lon},{DEFAULT_ORIGIN.alt}"
SCEN = "realpaths"
STATIONS = {"api": 101, "stdin": 102, "udp": 103, "tcp": 104, "zenoh": 105}


def _agent(procs, router, station, *extra, name="agent"):
    return procs.start(
        console("cp-agent"),
        "--scenario",
        SCEN,
        "--station-id",
        str(station),
        "--source",
        "real",
        "--origin",
        ORIGIN,
        "--connect",
        router,
        "--mode",
        "client",
        "--max-age-ms",
        "0",
        *extra,
        name=name,
    )


def _normalised(cpm: models.CPM) -> str:
    return cpm.model_copy(update={"header": cpm.header.model_copy(update={"station_id": 0})}).model_dump_json()


def test_one_trace_through_every_input_path_gives_identical_cpms(bus, router, procs):
    lines = TRACE.read_bytes().splitlines()
    n = len(lines)
    inbox = bus.subscribe(keys.all_of(SCEN, "cpm"), maxsize=10000)
    watch = bus.watch_alive(SCEN, role="agent")
    time.sleep(0.3)
    cmd_stdin = (
        f"(sleep 1.5; cat {TRACE}) | {console('cp-agent')} --scenario {SCEN} --station-id "
        f"{STATIONS['stdin']} --source real --input stdin --origin {ORIGIN} --connect {router} --mode client --max-age-ms 0"
    )
    p_stdin = procs.start("/bin/sh", "-c", cmd_stdin, name="stdin")
    udp_port, tcp_port = free_port(), free_port()
    p_udp = _agent(procs, router, STATIONS["udp"], "--input", f"udp:{udp_port}", name="udp")
    p_tcp = _agent(procs, router, STATIONS["tcp"], "--input", f"tcp:{tcp_port}", name="tcp")
    p_zen = _agent(procs, router, STATIONS["zenoh"], "--input", "zenoh", name="zenoh")
    for p in (p_udp, p_tcp, p_zen):
        procs.wait_output(p, "publishing on")
    deadline = time.monotonic() + 10
    while len(watch.alive_idents("agent")) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    # (the stdin agent may already be done: it ends at end of input)
    assert {"103", "104", "105"} <= watch.alive_idents("agent")
    time.sleep(0.5)  # let the agents' subscriptions reach the router

    # Python API: plain dicts through publish(ego, objects, stamp, frame)
    with RealVehicleAdapter(
        BusConfig(mode="client", connect=[router]),
        STATIONS["api"],
        ORIGIN,
        scenario=SCEN,
        window=StampWindow(max_age_ms=0),
    ) as api:  # a recorded trace
        time.sleep(0.5)
        assert "101" in watch.alive_idents("agent")
        for ln in lines:
            r = json.loads(ln)
            assert api.publish(r["ego"], r["objects"], stamp=r["stamp"], frame=r["frame"])
        # UDP: one datagram per record
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for ln in lines:
                s.sendto(ln, ("127.0.0.1", udp_port))
                time.sleep(0.003)
        # TCP: one NDJSON stream
        with socket.create_connection(("127.0.0.1", tcp_port)) as s:
            s.sendall(TRACE.read_bytes())
        # Zenoh: the vehicle's own stack puts CPMs on cp/<s>/real/<id>
        key = real_key(SCEN, STATIONS["zenoh"])
        for i, ln in enumerate(lines):
            v = record_to_view(validate_record(ln), STATIONS["zenoh"], DEFAULT_ORIGIN)
            bus.publish(key, cpm_from_view(v, seq=1000 + i, generation_time_ns=v.time_ns))
        got: dict[int, list[models.CPM]] = {s: [] for s in STATIONS.values()}
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(len(v) < n for v in got.values()):
            r = inbox.get(timeout=0.2)
            if r is not None:
                assert r.ok, r.rejected
                got[r.msg.header.station_id].append(r.msg)
        status = api.status()
    assert p_stdin.wait(timeout=10) == 0, procs.output(p_stdin)
    assert "source finished" in procs.output(p_stdin)
    counts = {k: len(got[s]) for k, s in STATIONS.items()}
    assert all(c == n for c in counts.values()), (
        counts,
        {k: procs.output(p)[-2000:] for k, p in [("udp", p_udp), ("tcp", p_tcp), ("zenoh", p_zen)]},
    )
    ref = [_normalised(c) for c in sorted(got[STATIONS["api"]], key=lambda c: c.header.seq)]
    for path, sid in STATIONS.items():
        mine = [_normalised(c) for c in sorted(got[sid], key=lambda c: c.header.seq)]
        assert mine == ref, path
    first = got[STATIONS["api"]][0]
    assert first.source == models.SourceKind.REAL and [c.header.seq for c in got[101]] == list(range(n))
    assert first.header.generation_time_ns == 1_797_163_200_000_000_000  # the vehicle's own UTC stamp
    assert len(first.objects) == 2 and first.objects[1].classification == models.ObjectClass.PERSON
    assert f"ok={n} rejected=0" in status and "age_ms p50=" in status


def test_bad_input_jump_and_stall_are_reported_and_the_adapter_keeps_publishing(bus, router, procs):
    sid = 110
    t0 = time.time_ns()
    recs = local_track(n=30, t0_ns=t0)
    inbox = bus.subscribe(keys.cpm(SCEN, sid), maxsize=1000)
    port = free_port()
    # the synthetic track runs 3 s ahead of the moment it is sent: allow that much future
    p = _agent(
        procs,
        router,
        sid,
        "--input",
        f"tcp:{port}",
        "--stall-s",
        "1.0",
        "--status-every",
        "0.5",
        "--max-future-ms",
        "5000",
        name="faults",
    )
    procs.wait_output(p, "publishing on")
    time.sleep(0.5)

    def rec_line(r: dict) -> bytes:
        return (json.dumps(r) + "\n").encode()

    def bad(path: str, value) -> bytes:
        r = json.loads(json.dumps(recs[10]))
        r["ego"][path] = value
        return rec_line(r)

    jump = json.loads(json.dumps(recs[10]))
    jump["ego"]["x"] += 500.0
    s = socket.create_connection(("127.0.0.1", port))
    try:
        s.sendall(b"".join(rec_line(r) for r in recs[:10]))
        s.sendall(b"{this is not json\n")
        s.sendall(bad("yaw", 250.0))  # degrees given as radians
        s.sendall(bad("speed", 50.0 * 3.6))  # km/h given as m/s
        s.sendall(rec_line({**recs[10], "frame": "wgs84"}))  # local x/y under a wgs84 frame
        s.sendall(rec_line(jump))  # GNSS jump of 500 m
        s.sendall(b"".join(rec_line(r) for r in recs[10:20]))
        time.sleep(2.0)  # stalled feed (--stall-s 1)
        procs.wait_output(p, "real feed stalled")
        s.sendall(b"".join(rec_line(r) for r in recs[20:30]))
        procs.wait_output(p, "real feed resumed")
        got = []
        deadline = time.monotonic() + 10
        while len(got) < 30 and time.monotonic() < deadline:
            r = inbox.get(timeout=0.2)
            if r is not None:
                got.append(r.msg)
        time.sleep(0.7)
        assert p.poll() is None, procs.output(p)
    finally:
        s.close()
    out = procs.output(p)
    assert [c.header.generation_time_ns for c in got] == [r["stamp"] for r in recs], out
    for text in [
        "[malformed_json]",
        "[wrong_units]",
        "yaw 250.0 is beyond 2π: degrees?",
        "180.0 m/s is implausible (648 km/h): km/h?",
        "[wrong_frame]",
        "frame is 'wgs84' but ego has local",
        "[gnss_jump]",
        "jumped 500.0 m",
        "real feed stalled: no input for",
        "real feed resumed after",
    ]:
        assert text in out, (text, out)
    status = [ln for ln in out.splitlines() if "generated=" in ln and "real in=" in ln][-1]
    assert "ok=30 rejected=5" in status and "gnss_jump: 1" in status and "malformed_json: 1" in status, status
    assert "wrong_units: 2" in status and "stalls=1" in status and "age_ms p50=" in status, status
