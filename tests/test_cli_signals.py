"""Stopping real processes: a client waiting for a router it cannot reach says so and stops on
the first signal; two signals back to back (a double Ctrl-C, GNU timeout) never hang a process."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import ROOT, console, free_port, wait_port
from helpers import samples

from cp_schemas import keys
from cp_schemas.bus import Bus, BusConfig

EXIT_BOUND_S = 30  # generous: the assertion is that the process exits at all


def _trace(tmp_path: Path) -> Path:
    """A replay-file source for cp-agent: a minute of views."""
    return samples.view_trace(tmp_path / "trace.ndjson")


def _ended(p: subprocess.Popen, out: str) -> int:
    try:
        return p.wait(timeout=EXIT_BOUND_S)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"still running {EXIT_BOUND_S} s after the signal:\n{out[-3000:]}") from None


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_client_without_its_router_says_it_waits_and_stops_on_the_first_signal(procs, tmp_path, sig):
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    agent = procs.start(
        console("cp-agent"),
        *("--station-id", "3", "--source", "replay-file", str(_trace(tmp_path))),
        *("--mode", "client", "--connect", endpoint),
        name="agent",
    )
    procs.wait_output(agent, lambda out: out.count(f"cp-agent: waiting for router {endpoint} (") >= 2, timeout=30)
    agent.send_signal(sig)
    assert _ended(agent, procs.output(agent)) == 130
    out = procs.output(agent)
    assert f"cp-agent: stopped while waiting for router {endpoint}" in out
    assert "Traceback" not in out


def test_cp_sim_waiting_for_its_router_stops_on_sigint_too(procs):
    """cp-sim keeps its own stop flag; it is the same signal-safe stop the bus waits on."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim = procs.start(console("cp-sim"), "--mode", "client", "--connect", endpoint, "--duration", "2", name="sim")
    procs.wait_output(sim, f"cp-sim: waiting for router {endpoint} (", timeout=60)
    sim.send_signal(signal.SIGINT)
    assert _ended(sim, procs.output(sim)) == 130
    assert "Traceback" not in procs.output(sim)


def test_a_client_started_before_its_router_links_once_the_router_is_up(procs, bus_less_router):
    port, start_router = bus_less_router
    endpoint = f"tcp/127.0.0.1:{port}"
    listener = procs.start(console("cp-listen"), "--scenario", "late", "--mode", "client", "--connect", endpoint)
    procs.wait_output(listener, f"cp-listen: waiting for router {endpoint} (", timeout=30)
    assert "listening on" not in procs.output(listener)
    start_router()
    procs.wait_output(listener, "listening on cp/late/**", timeout=30)

    with Bus(BusConfig(mode="client", connect=[endpoint])) as bus:
        out = ""
        deadline = time.monotonic() + 30
        while "cp/late/clock" not in out and time.monotonic() < deadline:
            bus.publish(keys.clock("late"), samples.clock())
            time.sleep(0.2)
            out = procs.output(listener)
    assert "cp/late/clock" in out, out[-3000:]
    assert listener.poll() is None


@pytest.fixture
def bus_less_router(procs):
    """A free port and a function that starts a cp-router on it (later, when the test says)."""
    port = free_port()

    def start() -> None:
        procs.start(console("cp-router"), "--listen", f"tcp/127.0.0.1:{port}", name="router")
        wait_port(port)

    return port, start


def test_a_client_without_a_certificate_against_a_locked_router_says_it_waits_and_stops(procs, tmp_path):
    certs = tmp_path / "certs"
    subprocess.run([str(ROOT / "deploy/secure/make-certs.sh"), str(certs), "router"], check=True, capture_output=True)
    port = free_port()
    procs.start(
        console("cp-router"),
        *("--secure", str(certs / "router"), "--listen", f"tls/127.0.0.1:{port}"),
        name="router",
    )
    wait_port(port)
    for endpoint in (f"tls/127.0.0.1:{port}", f"tcp/127.0.0.1:{port}"):  # no certificate; plain TCP
        listener = procs.start(console("cp-listen"), "--mode", "client", "--connect", endpoint, name="listen")
        procs.wait_output(listener, f"cp-listen: waiting for router {endpoint} (", timeout=30)
        listener.send_signal(signal.SIGINT)
        assert _ended(listener, procs.output(listener)) == 130
        assert "listening on" not in procs.output(listener)


def _running_agent(procs, router: str, tmp_path: Path) -> subprocess.Popen:
    agent = procs.start(
        console("cp-agent"),
        *("--scenario", "sig", "--station-id", "4", "--source", "replay-file", str(_trace(tmp_path))),
        *("--mode", "client", "--connect", router),
        name="agent",
    )
    procs.wait_output(agent, "publishing on cp/sig/cpm/4", timeout=60)
    return agent


def _running_fusion(procs, router: str) -> subprocess.Popen:
    fusion = procs.start(
        console("cp-fusion"),
        *("--scenario", "sig", "--grid-size", "64", "--particles", "64", "--mode", "client", "--connect", router),
        name="fusion",
    )
    procs.wait_output(fusion, "region main", timeout=60)
    return fusion


@pytest.mark.parametrize(
    "which,second",
    [("agent", signal.SIGINT), ("agent", signal.SIGTERM), ("fusion", signal.SIGINT), ("fusion", signal.SIGTERM)],
)
def test_two_signals_back_to_back_end_the_process(router, procs, tmp_path, which, second):
    p = _running_agent(procs, router, tmp_path) if which == "agent" else _running_fusion(procs, router)
    os.kill(p.pid, signal.SIGINT)
    os.kill(p.pid, second)
    code = _ended(p, procs.output(p))
    assert code in (0, 130), procs.output(p)[-3000:]  # stopped cleanly, or forced by the second signal
    assert "Traceback" not in procs.output(p)


def test_a_second_signal_while_stopping_forces_the_exit(router, procs, tmp_path):
    """A process that is slow to stop (here: SIGSTOPped after the first signal, so it cannot have
    finished) takes the second signal as 'now': exit 130 with a line saying so."""
    agent = _running_agent(procs, router, tmp_path)
    os.kill(agent.pid, signal.SIGSTOP)
    os.kill(agent.pid, signal.SIGINT)
    os.kill(agent.pid, signal.SIGTERM)
    os.kill(agent.pid, signal.SIGCONT)
    assert _ended(agent, procs.output(agent)) == 130
    assert "second signal while stopping: exiting now" in procs.output(agent)
