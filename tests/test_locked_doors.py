"""No side door on the locked bus (a real cp-router with TLS and access control on loopback):
a holder of agent 2's certificate tries every door to get something fused as station 1 (the
router, a peer-mode session that gossip would link to cp-fusion, a listener of cp-fusion's own:
it must hold none); the recorder's certificate declares an agent's liveliness token for a station the replay
certificate publishes; the replay certificate publishes forged grids, unsigned and signed with
agent 2's key. Nothing gets through, while the honest stations 1 and 2 are fused throughout."""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh
from conftest import ROOT, console, free_port, wait_port
from helpers.hostile import FUSION_FLAGS, cpm_at

from cp_schemas import keys, models, secure, signing
from cp_schemas.bus import Bus, BusConfig, zenoh_config

SCEN = "doors"
NAMES = ["router", "fusion-main", "agent-1", "agent-2", "recorder", "replay"]
GHOST = [(-20.0, -20.0)]


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("certs")
    subprocess.run([str(ROOT / "deploy/secure/make-certs.sh"), str(out), *NAMES], check=True, capture_output=True)
    return out


def _bus(certs: Path, name: str, endpoint: str, mode: str = "client") -> Bus:
    return Bus(BusConfig(mode=mode, connect=[endpoint], secure=certs / name))  # type: ignore[arg-type]


def test_no_process_but_the_router_listens_on_a_locked_bus(certs) -> None:
    ep = "tls/127.0.0.1:7447"
    zc = zenoh_config(BusConfig(mode="peer", connect=[ep], secure=certs / "fusion-main"))
    assert json.loads(zc.get_json("mode")) == "client"
    assert json.loads(zc.get_json("listen/endpoints")) == []
    with pytest.raises(secure.SecureConfigError, match="only cp-router listens"):
        zenoh_config(BusConfig(mode="peer", connect=[ep], listen=["tls/127.0.0.1:0"], secure=certs / "agent-2"))
    with pytest.raises(secure.SecureConfigError, match="--connect"):
        zenoh_config(BusConfig(mode="peer", secure=certs / "agent-2"))


def _gossip_peer(certs: Path, endpoint: str) -> zenoh.Session:
    """Agent 2's certificate in a raw peer session with a listener of its own: the link cp-fusion
    in peer mode would have opened to it, past the router's rules."""
    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("connect/endpoints", json.dumps([endpoint]))
    zc.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{free_port()}"]))
    zc.insert_json5("scouting/multicast/enabled", "false")
    secure.apply(zc, certs / "agent-2", [endpoint])
    return zenoh.open(zc)


def _listening(pid: int) -> list[str]:
    """The sockets process ``pid`` listens on (TCP in LISTEN, any bound UDP), read from /proc:
    the door a peer could open to it without passing the router."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        for row in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            cols = row.split()
            listens = cols[3] == "0A" if table.startswith("tcp") else True
            if cols[9] in inodes and listens:
                found.append(f"{table} {cols[1]}")
    return found


def _honest(bus: Bus, sid: int, stop: threading.Event) -> None:
    seq = 0
    while not stop.wait(0.05):
        seq += 1
        bus.publish(keys.cpm(SCEN, sid), cpm_at(sid, seq, time.time_ns(), objects=[(5.0, 5.0 * sid)]))


def _attack(certs: Path, endpoint: str, grids: list[tuple[bytes, bytes | None]]) -> dict[str, int]:
    """Every door at once for about 2 s; returns what was tried, by door."""
    tried: dict[str, int] = {}
    a2 = _bus(certs, "agent-2", endpoint, mode="peer")  # forced to client: the router's rules apply
    peer = _gossip_peer(certs, endpoint)
    rec = _bus(certs, "recorder", endpoint)
    rep = _bus(certs, "replay", endpoint)
    agent2_key = signing.Signer.from_file(certs / "agent-2" / signing.SIGNING_KEY_FILE)
    try:
        rec.declare_alive(SCEN, "agent", 3)  # another identity's token
        a2.declare_alive(SCEN, "agent", 1)
        peer.liveliness().declare_token(keys.alive(SCEN, "agent", 3))
        for i in range(40):
            ghost = cpm_at(1, 10_000 + i, time.time_ns() + 1_000_000, objects=GHOST).model_dump_json().encode()
            a2.publish(keys.cpm(SCEN, 1), ghost)
            peer.put(keys.cpm(SCEN, 1), ghost)
            rep.publish(keys.cpm(SCEN, 3), cpm_at(3, i + 1, time.time_ns(), objects=GHOST))
            if i < len(grids):
                k = keys.grid(SCEN, "main")
                rep.session.put(k, grids[i][0] + b" ")  # a forged grid, unsigned
                rep.session.put(k, grids[i][0], attachment=agent2_key.attachment(k, grids[i][0]))  # another key
                tried["grid"] = tried.get("grid", 0) + 1
            time.sleep(0.05)
        tried.update(router=40, gossip=40, token=40)
    finally:
        for b in (a2, rec, rep):
            b.close()
        peer.close()  # type: ignore[no-untyped-call]
    return tried


def test_every_door_is_closed_to_another_identity(certs, procs) -> None:
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = procs.start(
        console("cp-router"),
        *("--scenario", SCEN, "--secure", str(certs / "router"), "--listen", endpoint, "--acl-agents", "1-2"),
        name="router",
    )
    wait_port(port)
    # cp-fusion in its default --mode peer: on a locked bus it is a client of the router
    fusion = procs.start(
        console("cp-fusion"),
        *("--scenario", SCEN, "--connect", endpoint, "--secure", str(certs / "fusion-main"), *FUSION_FLAGS),
        name="fusion",
    )
    procs.wait_output(fusion, "signing grids")
    # the direct door: cp-fusion, in its default peer mode, holds no listener a peer could link to
    assert _listening(fusion.pid) == [], f"cp-fusion listens on {_listening(fusion.pid)}"
    assert _listening(router.pid), "the router's listener is not seen: the check above proves nothing"
    pub = certs / "fusion-main" / signing.PUBLIC_KEY_FILE
    watcher = _bus(certs, "recorder", endpoint)
    reports = watcher.subscribe(keys.reliability(SCEN, "main"), maxsize=100000)
    strict = watcher.subscribe(
        keys.grid(SCEN, "main"), verifier=signing.Verifier.from_files([pub]), require_signed=True
    )
    cpm1 = watcher.subscribe(keys.cpm(SCEN, 1), maxsize=100000)
    agents = {sid: _bus(certs, f"agent-{sid}", endpoint) for sid in (1, 2)}
    stop = threading.Event()
    threads = []
    try:
        for sid, b in agents.items():
            b.declare_alive(SCEN, "agent", sid)
            threads.append(threading.Thread(target=_honest, args=(b, sid, stop), daemon=True))
            threads[-1].start()
        seen: list[models.ReliabilityReport] = []
        while not any({a.station_id for a in r.agents} == {1, 2} for r in seen):
            r = reports.get(timeout=20)
            assert r is not None, "stations 1 and 2 were never fused"
            seen.append(r.msg)  # type: ignore[arg-type]
        grids: list[tuple[bytes, bytes | None]] = []
        while len(grids) < 5:
            g = strict.get(timeout=10)
            assert g is not None and g.ok and g.signature == "verified"
            grids.append((g.payload, g.attachment))
        tried = _attack(certs, endpoint, grids)
        t_end = time.monotonic() + 1.5  # reports of the steps after the last attempt
        while time.monotonic() < t_end:
            seen += [r.msg for r in reports.drain() if r.ok]  # type: ignore[misc]
            time.sleep(0.1)
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=2)
        for b in agents.values():
            b.close()
    strict.drain()
    rejects = strict.rejects.snapshot()
    sources_of_1 = {r.source for r in cpm1.drain()}
    watcher.close()
    assert tried == {"grid": 5, "router": 40, "gossip": 40, "token": 40}
    last = seen[-1].inputs
    assert last.duplicate_source == 0, "a second session's CPM on station 1's key reached fusion"
    assert sources_of_1 == {str(agents[1].session.zid())}, sources_of_1
    assert all(3 not in r.inputs.agents_alive for r in seen), "another identity's agent token was admitted"
    assert all(3 not in {a.station_id for a in r.agents} for r in seen), "station 3 was fused"
    assert {a.station_id for a in seen[-1].agents} == {1, 2}
    assert not any(a.excluded for r in seen for a in r.agents)
    # the forged grids: the ACL refuses the replay identity nothing on grid keys, the signatures do
    assert rejects == {"unsigned:attachment": 5, "bad_signature:unknown_key:attachment": 5}, rejects
