"""A locked bus on loopback: a real cp-router with TLS mutual authentication and access control
(deploy/secure/make-certs.sh certificates, --secure, --acl-agents). An honest agent's CPMs reach
the recorder identity; a process without a certificate cannot connect; an agent publishing on
another agent's key is refused by the router while the honest run goes on."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import pytest
import zenoh
from conftest import ROOT, console, free_port, wait_port
from helpers.hostile import cpm_at

from cp_schemas import keys
from cp_schemas.bus import Bus, BusConfig

SCEN = "locked"
NAMES = ["router", "recorder", "fusion-main", "agent-1", "agent-2"]


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("certs")
    subprocess.run([str(ROOT / "deploy/secure/make-certs.sh"), str(out), *NAMES], check=True, capture_output=True)
    return out


def _bus(certs: Path, name: str, endpoint: str) -> Bus:
    return Bus(BusConfig(mode="client", connect=[endpoint], secure=certs / name))


def test_only_certified_processes_connect_and_agents_publish_only_their_own_keys(certs, procs):
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = procs.start(
        console("cp-router"),
        "--scenario",
        SCEN,
        "--secure",
        str(certs / "router"),
        "--listen",
        endpoint,
        "--acl-agents",
        "1-2",
        name="router",
    )
    wait_port(port)
    reader = _bus(certs, "recorder", endpoint)
    agent1 = _bus(certs, "agent-1", endpoint)
    agent2 = _bus(certs, "agent-2", endpoint)
    try:
        inbox = reader.subscribe(keys.all_of(SCEN, "cpm"), maxsize=1000)
        time.sleep(1.0)
        now = time.time_ns()
        for i in range(10):
            agent1.publish(keys.cpm(SCEN, 1), cpm_at(1, i, now + i))  # its own key: delivered
            agent2.publish(keys.cpm(SCEN, 1), cpm_at(1, 1000 + i, now + i))  # agent 1's key: refused
            agent2.publish(keys.grid(SCEN, "main"), b"{}")  # only fusion-main may publish grids
            time.sleep(0.02)
        agent2.publish(keys.cpm(SCEN, 2), cpm_at(2, 5, now))  # and its own key still works
        got = []
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(got) < 11:
            r = inbox.get(timeout=0.2)
            if r is not None:
                got.append((r.key, r.msg.header.seq))
        time.sleep(0.5)
        got += [(r.key, r.msg.header.seq) for r in inbox.drain()]
    finally:
        for b in (reader, agent1, agent2):
            b.close()
    assert sorted(got) == sorted([(keys.cpm(SCEN, 1), i) for i in range(10)] + [(keys.cpm(SCEN, 2), 5)]), got
    assert router.poll() is None, procs.output(router)


def test_a_process_without_a_certificate_is_refused(certs, procs):
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    procs.start(
        console("cp-router"),
        "--scenario",
        SCEN,
        "--secure",
        str(certs / "router"),
        "--listen",
        endpoint,
        "--acl-agents",
        "1",
        name="router",
    )
    wait_port(port)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/timeout_ms", "3000")
    conf.insert_json5("connect/exit_on_failure", "true")
    # trusts the router's CA but has no certificate of its own: mutual authentication fails
    conf.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(certs / "ca.pem")}))
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf)
    plain = zenoh.Config()  # and plain TCP finds nobody to talk to
    plain.insert_json5("mode", '"client"')
    plain.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    plain.insert_json5("scouting/multicast/enabled", "false")
    plain.insert_json5("connect/timeout_ms", "3000")
    plain.insert_json5("connect/exit_on_failure", "true")
    with pytest.raises(zenoh.ZError):
        zenoh.open(plain)


def test_secure_flag_refuses_plain_endpoints(certs):
    from cp_schemas.secure import SecureConfigError

    with pytest.raises(SecureConfigError, match="tls/HOST:PORT"):
        Bus(BusConfig(mode="client", connect=["tcp/127.0.0.1:7447"], secure=certs / "agent-1"))
    with pytest.raises(SecureConfigError, match="missing"):
        Bus(BusConfig(mode="client", connect=["tls/127.0.0.1:7447"], secure=certs / "nobody"))


def test_a_locked_run_fuses_the_certified_agent(certs, procs):
    """cp-fusion --secure on a locked router: the agent's liveliness token and CPMs pass the
    rules, fusion's grids reach the recorder identity, an impostor's grid does not."""
    from helpers.hostile import FUSION_FLAGS

    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    procs.start(
        console("cp-router"),
        "--scenario",
        SCEN,
        "--secure",
        str(certs / "router"),
        "--listen",
        endpoint,
        "--acl-agents",
        "1-2",
        name="router",
    )
    wait_port(port)
    fusion = procs.start(
        console("cp-fusion"),
        "--scenario",
        SCEN,
        "--mode",
        "client",
        "--connect",
        endpoint,
        "--secure",
        str(certs / "fusion-main"),
        *FUSION_FLAGS,
        name="fusion",
    )
    reader = _bus(certs, "recorder", endpoint)
    agent = _bus(certs, "agent-1", endpoint)
    impostor = _bus(certs, "agent-2", endpoint)
    try:
        grids = reader.subscribe(keys.grid(SCEN, "main"), maxsize=1000)
        agent.declare_alive(SCEN, "agent", 1)
        fused = []
        deadline = time.monotonic() + 20
        seq = 0
        while time.monotonic() < deadline and len(fused) < 5:
            seq += 1
            agent.publish(keys.cpm(SCEN, 1), cpm_at(1, seq, time.time_ns()))
            impostor.publish(keys.grid(SCEN, "main"), b'{"forged": true}')
            for r in grids.drain():
                assert r.ok, r.rejected  # every grid is fusion's: the forged ones never arrive
                if 1 in r.msg.header.agents:
                    fused.append(r.msg)
            time.sleep(0.05)
    finally:
        for b in (reader, agent, impostor):
            b.close()
    assert len(fused) >= 5, procs.output(fusion)[-3000:]
