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
NAMES = ["router", "recorder", "fusion-main", "agent-1", "agent-2", "sim", "etsi-bridge", "replay", "listen"]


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


def _locked_router(procs, certs: Path, *acl: str) -> str:
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    procs.start(
        console("cp-router"),
        *("--scenario", SCEN, "--secure", str(certs / "router"), "--listen", endpoint, *acl),
        name="router",
    )
    wait_port(port)
    return endpoint


def test_a_locked_recording_holds_the_map_frame_and_the_bridged_obu(certs, procs, tmp_path):
    """cp-sim's map frame (published and served to queries), the ETSI bridge (it fetches the
    frame from cp-sim through the router, then puts its OBU station's CPMs) and cp-record, each
    with its own certificate on a locked router: the recording holds the map frame and the OBU's
    CPMs; the bridge's try at an agent's key is dropped. cp-replay (certificate replay) puts the
    log back on the locked bus and a cp-listen identity hears it."""
    import socket

    from helpers.etsi_asn1 import asn1_dir
    from test_etsi_bridge import _obu_cpm

    from cp_schemas.etsi import asn1
    from cp_schemas.etsi.codec import EtsiCodec
    from cp_schemas.etsi.convert import GeoContext
    from cp_schemas.geodesy import Origin
    from sim_bridge.mcap_io import reader

    endpoint = _locked_router(procs, certs, "--acl-agents", "1", "--acl-bridge", "900")
    common = ["--scenario", SCEN, "--mode", "client", "--connect", endpoint]
    log = tmp_path / "locked.mcap"
    rec = procs.start(console("cp-record"), *common, "--secure", str(certs / "recorder"), "--out", str(log), name="rec")
    procs.wait_output(rec, "recording", timeout=60)
    sim = procs.start(
        console("cp-sim"),
        *common,
        *("--secure", str(certs / "sim"), "--sumocfg", str(ROOT / "scenarios/roundabout/roundabout.sumocfg")),
        *("--pace", "realtime", "--duration", "6", "--connected", "none", "--truth-grid-every", "0"),
        name="sim",
    )
    udp_port = free_port()
    bridge = procs.start(
        console("cp-etsi-bridge"),
        *common,
        *("--secure", str(certs / "etsi-bridge"), "--asn1-dir", str(asn1_dir()), "--map-timeout", "60"),
        *("--obu-listen", str(udp_port)),
        name="bridge",
    )
    out = procs.wait_output(bridge, "bridging", timeout=90)  # the frame came through the locked router
    assert "(scenario)" in out, out  # cp-sim's origin, from the scenario, not a flag
    etsi = EtsiCodec(asn1.load(asn1_dir()), GeoContext(Origin.parse("48.2656,11.6707,480"), utc_offset_ns=0))
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    time.sleep(0.5)
    for i in range(10):
        for station in (900, 1):  # its own OBU station, and agent 1's id: that one the router drops
            cpm = _obu_cpm(time.time_ns(), 4, ego_x=0.1 * i)
            cpm = cpm.model_copy(update={"header": cpm.header.model_copy(update={"station_id": station})})
            for d in etsi.encode_segments(cpm)[0]:
                udp.sendto(d, ("127.0.0.1", udp_port))
        time.sleep(0.1)
    assert sim.wait(timeout=120) == 0, procs.output(sim)[-3000:]
    rec.terminate()
    assert rec.wait(timeout=30) == 0, procs.output(rec)[-3000:]
    by_key: dict[str, int] = {}
    for k, _m, _l, _p in reader.iter_models(log):
        by_key[k] = by_key.get(k, 0) + 1
    assert by_key.get(keys.map_frame(SCEN), 0) >= 2, by_key  # re-published every second, recorded
    assert by_key.get(keys.cpm(SCEN, 900)) == 10, (by_key, procs.output(bridge)[-2000:])
    assert keys.cpm(SCEN, 1) not in by_key, by_key
    assert keys.clock(SCEN) in by_key and keys.truth(SCEN) in by_key, by_key

    listen = _bus(certs, "listen", endpoint)
    try:
        heard = listen.subscribe(f"cp/{SCEN}/**", maxsize=100000)
        time.sleep(1.0)
        replay = procs.start(
            console("cp-replay"),
            *common,
            *("--secure", str(certs / "replay"), "--as-fast-as-possible", str(log)),
            name="replay",
        )
        assert replay.wait(timeout=120) == 0, procs.output(replay)[-3000:]
        time.sleep(1.0)
        got = [r.key for r in heard.drain() if r.ok]
    finally:
        listen.close()
    assert got.count(keys.map_frame(SCEN)) == by_key[keys.map_frame(SCEN)], got[:20]
    assert got.count(keys.cpm(SCEN, 900)) == 10
