"""The bus between real OS processes through a real router on loopback."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
from conftest import ROOT, console, free_port, wait_port
from helpers import samples

from cp_schemas import keys
from cp_schemas.bus import Bus, BusConfig

HERE = Path(__file__).parent
ENV = {"PYTHONPATH": f"{HERE}{os.pathsep}{ROOT}"}


def _collect(inbox, want: int, timeout: float) -> list:
    out, deadline = [], time.monotonic() + timeout
    while len(out) < want and time.monotonic() < deadline:
        r = inbox.get(timeout=0.2)
        if r is not None:
            out.append(r)
    return out


def test_every_model_round_trips_between_processes(bus, router, procs):
    inbox = bus.subscribe("cp/rt/**")
    p = procs.start(sys.executable, "-m", "helpers.publish_samples", router, "rt", name="pub", env=ENV)
    got = _collect(inbox, len(samples.ALL), 15)
    p.wait(timeout=15)
    assert p.returncode == 0, procs.output(p)
    by_kind = {keys.parse(r.key).kind: r.msg for r in got}
    assert set(by_kind) == set(samples.ALL)
    for kind, make in samples.ALL.items():
        assert by_kind[kind] == make(), kind


def test_bad_messages_are_counted_and_good_ones_still_arrive(bus, router, procs):
    inbox = bus.subscribe("cp/bad/**")
    p = procs.start(
        sys.executable, "-m", "helpers.publish_samples", router, "bad", "--bad", "--repeat", "3", name="pub", env=ENV
    )
    # each repeat: one good message of every model, then 7 bad CPM payloads
    n_good = len(samples.ALL)
    got = _collect(inbox, 3 * (n_good + 7), 20)
    p.wait(timeout=20)
    good = [r for r in got if r.ok]
    assert len(good) == 3 * n_good
    reasons = inbox.rejects.snapshot()
    assert reasons == {
        "malformed_json": 3,
        "truncated_json": 3,
        "not_finite:originating_vehicle.x": 3,
        "too_long:objects": 3,
        "wrong_version:header.protocol_version": 3,
        "unknown_field:evil": 3,
        "out_of_range:originating_vehicle.vx": 3,
    }, reasons


def test_listener_process_reports_rejections_and_keeps_receiving(router, procs):
    listener = procs.start(console("cp-listen"), "cp/lst/**", "--connect", router, name="listen")
    time.sleep(1.0)
    pub = procs.start(
        sys.executable, "-m", "helpers.publish_samples", router, "lst", "--bad", "--repeat", "2", name="pub", env=ENV
    )
    pub.wait(timeout=20)
    time.sleep(0.5)
    assert listener.poll() is None, "cp-listen died on bad input"
    out = procs.output(listener)
    assert out.count("REJECTED") == 14
    assert "wrong_version" in out and "not_finite" in out
    assert out.count("cp/lst/cpm/7 ") >= 2 + 14 and out.count("cp/lst/grid/main") == 2


def test_agent_sigkill_is_noticed_within_two_seconds(bus, router, procs, tmp_path):
    trace = samples.view_trace(tmp_path / "trace.ndjson")
    watch = bus.watch_alive("kill", role="agent")
    agent = procs.start(
        console("cp-agent"),
        "--scenario",
        "kill",
        "--station-id",
        "5",
        "--source",
        "replay-file",
        str(trace),
        "--connect",
        router,
        name="agent",
    )
    deadline = time.monotonic() + 15
    while "5" not in watch.alive_idents("agent") and time.monotonic() < deadline:
        time.sleep(0.05)
    assert "5" in watch.alive_idents("agent"), procs.output(agent)
    while watch.get(timeout=0) is not None:
        pass
    os.kill(agent.pid, signal.SIGKILL)
    t_kill = time.monotonic()
    ev = watch.get(timeout=5)
    assert ev is not None and not ev.alive and ev.ident == "5"
    assert time.monotonic() - t_kill < 2.0


def test_peer_to_peer_without_router(procs, tmp_path):
    port = free_port()
    listen = f"tcp/127.0.0.1:{port}"
    with Bus(BusConfig(mode="peer", listen=[listen])) as a:
        inbox = a.subscribe("cp/p2p/**")
        wait_port(port)
        p = procs.start(sys.executable, "-m", "helpers.publish_samples", listen, "p2p", name="pub", env=ENV)
        got = _collect(inbox, len(samples.ALL), 15)
        p.wait(timeout=15)
        assert {keys.parse(r.key).kind for r in got} == set(samples.ALL)


def _trace(path: Path, hz: float, seconds: float) -> None:
    n = int(hz * seconds)
    with path.open("w") as fh:
        for i in range(n):
            v = samples.view(0).model_copy(update={"time_ns": int(i * 1e9 / hz)})
            fh.write(v.model_dump_json() + "\n")


def _link_agent(procs, router, trace: Path, station: int, *link: str):
    return procs.start(
        console("cp-agent"),
        "--scenario",
        "link",
        "--station-id",
        str(station),
        "--source",
        "replay-file",
        str(trace),
        "--rate-hz",
        "40",
        *link,
        "--connect",
        router,
        name=f"agent{station}",
    )


def _ages_ms(got: list) -> np.ndarray:
    gen = np.array([r.msg.header.generation_time_ns for r in got], dtype=np.int64)
    return (np.array([r.recv_ns for r in got]) - gen) / 1e6


def test_rate_delay_jitter_loss_are_what_a_subscriber_measures(bus, router, procs, tmp_path):
    """The shaped agent's ages are compared with an unshaped agent's, run at the same time on
    the same machine: what the link adds is the difference, whatever the machine's own
    scheduling latency is that minute (a loaded CI machine added ~30 ms to both)."""
    trace = tmp_path / "trace.ndjson"
    _trace(trace, hz=100, seconds=12)
    inbox = bus.subscribe(keys.cpm("link", 9), maxsize=100000)
    base_inbox = bus.subscribe(keys.cpm("link", 8), maxsize=100000)
    time.sleep(0.3)
    link = ("--delay-ms", "80", "--jitter-ms", "20", "--loss", "0.1")
    agent = _link_agent(procs, router, trace, 9, *link)
    base = _link_agent(procs, router, trace, 8)
    got = []
    deadline = time.monotonic() + 30
    while (agent.poll() is None or base.poll() is None) and time.monotonic() < deadline:
        r = inbox.get(timeout=0.2)
        if r is not None:
            got.append(r)
    got += inbox.drain()
    base_got = base_inbox.drain()
    assert agent.returncode == 0, procs.output(agent)
    assert base.returncode == 0, procs.output(base)
    seqs = np.array([r.msg.header.seq for r in got])
    gen = np.array([r.msg.header.generation_time_ns for r in got], dtype=np.int64)
    generated = seqs.max() + 1
    assert generated > 400  # 12 s at 40 Hz, minus start-up
    # rate: generation stamps are 25 ms apart on the source clock
    span_s = (gen.max() - gen.min()) / 1e9
    assert abs(generated / span_s - 40) < 2.0
    loss = 1 - len(set(seqs.tolist())) / generated
    assert 0.05 < loss < 0.16, loss
    assert len(seqs) == len(set(seqs.tolist())), "duplicates"
    # the unshaped agent loses nothing
    base_seqs = [r.msg.header.seq for r in base_got]
    assert len(set(base_seqs)) == max(base_seqs) + 1
    ages, base_ages = _ages_ms(got), _ages_ms(base_got)
    added = np.mean(ages) - np.mean(base_ages)
    assert abs(added - 80) < 8, (np.mean(ages), np.mean(base_ages))
    jitter = np.sqrt(max(0.0, np.var(ages) - np.var(base_ages)))
    assert 13 < jitter < 27, (np.std(ages), np.std(base_ages))
    # jitter of 20 ms at 25 ms spacing reorders some messages: detectable by seq
    assert np.sum(np.diff(seqs) < 0) > 0
