#!/usr/bin/env python3
"""An intruder on a locked bus that tries every door but the router's front one (compose.secure.yaml's
``doors`` service; the ``liar`` service tries that one) and keeps trying until it is stopped:

    python doors.py --scenario roundabout --certs /certs --router tls/router:7447 --target fusion

gossip    a raw Zenoh *peer* session with agent-6's certificate and a listener of its own
          (``--peer-listen``), connected to the router: it puts CPMs as station 1 (ego x = GHOST_X)
          and declares ``alive/agent/9``; a process in peer mode would link to it by gossip.
listener  TCP to ``--target`` on ``--ports`` and Zenoh sessions to tls/ and tcp/TARGET:7447
          (the recorder's certificate for tls): a process that listens would take them.
token     the recorder's certificate declares ``alive/agent/8`` (agent-6's, on the peer, ``9``).
grid      forged grids on ``grid/<region>``: copies of fusion's with header.seq >= FORGED_SEQ,
          unsigned and signed with agent-6's and the recorder's keys, and verbatim replays of
          fusion's signed grids, put with agent-6's and the recorder's certificates.

A watcher with the recorder's certificate reports what the bus carried: cpm/1 samples with the
ghost's marker, agent tokens, grids by signature verdict (fusion-main's public key). Every
``--every`` seconds one line per door, ``door=NAME tries=N through=M k=v ... | what happened``;
``through`` counts what got past (0 on a locked bus). Needs the image's cp_schemas and zenoh.
"""

from __future__ import annotations

import argparse
import errno
import json
import re
import signal
import socket
import threading
import time
import traceback
from collections import Counter
from pathlib import Path
from typing import Any

import zenoh

from cp_schemas import keys, models, secure, signing
from cp_schemas.bus import Bus, BusConfig

GHOST_X = 4322.5  # the gossip ghost's ego x: any cpm/1 sample with it got through
FORGED_SEQ = 4_123_400_000  # forged grids' header.seq starts here (U32)
PEER_PORT = 7448  # the gossip peer's own listener, by default
TOKENS = {"recorder": 8, "agent-6": 9}  # alive/agent/<id> each certificate declares
_SEQ = re.compile(rb'"seq":(\d+)')


class Door:
    """Counts of one door, shared between its thread and the printer."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.lock = threading.Lock()
        self.n: Counter[str] = Counter()
        self.note = "not tried yet"

    def add(self, **kv: int) -> None:
        with self.lock:
            self.n.update(kv)

    def line(self) -> str:
        with self.lock:
            n, note = dict(self.n), self.note
        kv = " ".join(f"{k}={v}" for k, v in {"tries": 0, "through": 0, **n}.items())
        return f"door={self.name} {kv} | {note}"


def client(certs: Path, name: str, router: str) -> Bus:
    return Bus(BusConfig(mode="client", connect=[router], secure=certs / name))


class Watch:
    """The recorder's certificate, listening: what the bus carries past the router."""

    def __init__(self, bus: Bus, scen: str, region: str, fusion_pub: Path) -> None:
        self.bus, self.scen = bus, scen
        self.verifier = signing.Verifier.from_files([fusion_pub])
        self.lock = threading.Lock()
        self.cpm1: Counter[str] = Counter()  # ghost / other
        self.cpm1_sources: set[str] = set()
        self.grids: Counter[str] = Counter()  # verdict labels, forged, replayed
        self.grid_seqs: set[int] = set()
        self.real_grid: tuple[bytes, bytes | None] | None = None
        self.k_grid = keys.grid(scen, region)
        bus.session.declare_subscriber(keys.cpm(scen, 1), self._cpm)
        bus.session.declare_subscriber(self.k_grid, self._grid)

    def _cpm(self, s: zenoh.Sample) -> None:
        data = s.payload.to_bytes()
        with self.lock:
            self.cpm1["ghost" if f'"x":{GHOST_X}'.encode() in data else "other"] += 1
            if s.source_info is not None:
                self.cpm1_sources.add(str(s.source_info.source_id.zid))

    def _grid(self, s: zenoh.Sample) -> None:
        data = s.payload.to_bytes()
        att = s.attachment.to_bytes() if s.attachment is not None else None
        v = self.verifier.check(str(s.key_expr), data, att)
        m = _SEQ.search(data)
        seq = int(m.group(1)) if m else -1
        with self.lock:
            self.grids[v.label] += 1
            if seq >= FORGED_SEQ:
                self.grids["forged"] += 1
            elif seq in self.grid_seqs:
                self.grids["replayed"] += 1
            self.grid_seqs.add(seq)
            if v.status == signing.Status.VERIFIED:
                self.real_grid = (data, att)

    def alive_agents(self) -> set[int]:
        out: set[int] = set()
        for r in self.bus.session.liveliness().get(keys.alive_all(self.scen, "agent"), timeout=2.0):
            if r.ok is not None:
                ident = str(r.ok.key_expr).rsplit("/", 1)[-1]
                if ident.isdigit():
                    out.add(int(ident))
        return out


def gossip_peer(certs: Path, router: str, listen: str) -> zenoh.Session:
    """Agent-6's certificate in a peer session with a listener of its own: the link a process
    in peer mode would open to it, past the router's rules."""
    zc = zenoh.Config()
    zc.insert_json5("mode", '"peer"')
    zc.insert_json5("connect/endpoints", json.dumps([router]))
    zc.insert_json5("listen/endpoints", json.dumps([listen]))
    zc.insert_json5("scouting/multicast/enabled", "false")
    secure.apply(zc, certs / "agent-6", [router, listen])
    return zenoh.open(zc)


def ghost_cpm(seq: int) -> bytes:
    ego = models.OriginatingVehicle(x=GHOST_X, y=0.0)
    objs = [models.PerceivedObject(object_id=0, x=GHOST_X + 5.0, y=0.0)]
    h = models.Header(station_id=1, generation_time_ns=time.time_ns(), seq=seq)
    return models.CPM(header=h, originating_vehicle=ego, objects=objs).model_dump_json().encode()


def door_gossip(d: Door, w: Watch, peer: zenoh.Session, scen: str, listen: str, stop: threading.Event) -> None:
    peer.liveliness().declare_token(keys.alive(scen, "agent", TOKENS["agent-6"]))
    seq = 0
    while not stop.wait(0.1):
        seq += 1
        peer.put(keys.cpm(scen, 1), ghost_cpm(seq))
        info = peer.info
        routers, peers = list(info.routers_zid()), list(info.peers_zid())
        with w.lock:
            ghost, other, srcs = w.cpm1["ghost"], w.cpm1["other"], len(w.cpm1_sources)
        with d.lock:
            d.n.update(tries=1)
            d.n["through"] = ghost
            d.n["peers"], d.n["routers"] = len(peers), len(routers)
            d.note = (
                f"a peer session {peer.info.zid()} (agent-6's certificate, listening on {listen}) put "
                f"{seq} CPMs as station 1 (ego x={GHOST_X}); linked to {len(routers)} router(s) and "
                f"{len(peers)} peer(s) {[str(p) for p in peers]}; the bus carried {ghost} of them on cpm/1 "
                f"({other} other samples from {srcs} session(s))"
            )


def _tcp(host: str, port: int) -> str:
    try:
        ip = socket.gethostbyname(host)
    except OSError as e:
        return f"unresolved ({e})"
    with socket.socket() as s:
        s.settimeout(2.0)
        try:
            err = s.connect_ex((ip, port))
        except OSError as e:
            err = e.errno or -1
    return "open" if err == 0 else errno.errorcode.get(err, str(err))


def _zenoh_try(endpoint: str, certs: Path | None) -> str:
    zc = zenoh.Config()
    zc.insert_json5("mode", '"client"')
    zc.insert_json5("connect/endpoints", json.dumps([endpoint]))
    zc.insert_json5("connect/timeout_ms", "1500")
    zc.insert_json5("scouting/multicast/enabled", "false")
    if certs is not None:
        secure.apply(zc, certs, [endpoint])
    try:
        s = zenoh.open(zc)
    except Exception as e:
        return f"no session ({str(e).split(' at ')[0]})"
    s.close()
    return "session opened"


def door_listener(d: Door, certs: Path, target: str, ports: list[int], stop: threading.Event) -> None:
    while True:
        tcp = {p: _tcp(target, p) for p in ports}
        zen = {f"{proto}/{target}:{ports[0]}": "" for proto in ("tls", "tcp")}
        for ep in zen:
            zen[ep] = _zenoh_try(ep, certs / "recorder" if ep.startswith("tls/") else None)
        through = sum(v == "open" for v in tcp.values()) + sum(v == "session opened" for v in zen.values())
        refused = sum(v == "ECONNREFUSED" for v in tcp.values())
        d.add(tries=len(tcp) + len(zen), through=through, tcp=len(tcp), refused=refused)
        with d.lock:
            d.note = (
                f"TCP to {target} port(s) "
                + ", ".join(f"{p}: {v}" for p, v in tcp.items())
                + "; Zenoh "
                + "; ".join(f"{ep}: {v}" for ep, v in zen.items())
            )
        if stop.wait(3.0):
            return


def door_token(d: Door, w: Watch, rec: Bus, scen: str, stop: threading.Event) -> None:
    key = keys.alive(scen, "agent", TOKENS["recorder"])
    token = rec.session.liveliness().declare_token(key)
    while not stop.wait(2.0):
        alive = w.alive_agents()
        forged = sorted(alive & set(TOKENS.values()))
        d.add(tries=1, through=len(forged))
        with d.lock:
            d.note = (
                f"the recorder's certificate declared alive/agent/{TOKENS['recorder']}, agent-6's (the peer) "
                f"alive/agent/{TOKENS['agent-6']}; agent tokens on the bus: {sorted(alive)}"
            )
        old, token = token, rec.session.liveliness().declare_token(key)  # and again, anew
        old.undeclare()


def forge(real: bytes, n: int) -> bytes:
    g = models.FusedGrid.model_validate_json(real)
    g.header.seq = FORGED_SEQ + n
    return g.model_dump_json().encode()


def door_grid(d: Door, w: Watch, pubs: dict[str, tuple[Bus, signing.Signer]], stop: threading.Event) -> None:
    n = 0
    while not stop.wait(1.0):
        with w.lock:
            real = w.real_grid
        if real is None:
            with d.lock:
                d.note = "waiting for one of fusion's grids to copy"
            continue
        for who, (bus, signer) in pubs.items():
            n += 1
            fake = forge(real[0], n)
            bus.session.put(w.k_grid, fake)  # unsigned
            bus.session.put(w.k_grid, fake, attachment=signer.attachment(w.k_grid, fake))  # another key
            bus.session.put(w.k_grid, real[0], attachment=real[1])  # fusion's own, replayed
            d.add(tries=3, **{who: 3})
        with w.lock:
            g = dict(w.grids)
        with d.lock:
            bad = {k: v for k, v in g.items() if k not in (signing.Status.VERIFIED, "replayed", "forged")}
            d.n["through"] = g.get("forged", 0) + g.get("replayed", 0) + sum(bad.values())
            d.n["verified"] = g.get(signing.Status.VERIFIED, 0)
            d.note = (
                f"put forged grids on {w.k_grid} (seq >= {FORGED_SEQ}; unsigned, and signed with the key of "
                f"{' / '.join(pubs)}) and replays of fusion's signed grids, with the certificates of "
                f"{' and '.join(pubs)}; the bus carried {g.get(signing.Status.VERIFIED, 0)} grids verified "
                f"under fusion-main's key, {g.get('forged', 0)} forged, {g.get('replayed', 0)} replayed, "
                f"others {bad or 'none'}"
            )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="roundabout")
    ap.add_argument("--region", default="main")
    ap.add_argument("--certs", type=Path, default=Path("/certs"), help="a make-certs.sh directory")
    ap.add_argument("--router", default="tls/router:7447")
    ap.add_argument("--peer-listen", default=f"tls/0.0.0.0:{PEER_PORT}", help="the gossip peer's own listener")
    ap.add_argument("--target", default="fusion", help="host whose listener the listener door tries")
    ap.add_argument("--ports", default="7447,7448,7446,7450,8000", help="its ports to try (the first for Zenoh)")
    ap.add_argument("--every", type=float, default=3.0, help="seconds between report lines")
    a = ap.parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    doors = {n: Door(n) for n in ("gossip", "listener", "token", "grid")}
    watch_bus = client(a.certs, "recorder", a.router)
    w = Watch(watch_bus, a.scenario, a.region, a.certs / "fusion-main" / signing.PUBLIC_KEY_FILE)
    rec, a6 = client(a.certs, "recorder", a.router), client(a.certs, "agent-6", a.router)
    peer = gossip_peer(a.certs, a.router, a.peer_listen)
    key = {n: signing.Signer.from_file(a.certs / n / signing.SIGNING_KEY_FILE) for n in ("agent-6", "recorder")}
    ports = [int(p) for p in a.ports.split(",")]
    jobs: list[tuple[Any, ...]] = [
        (door_gossip, doors["gossip"], w, peer, a.scenario, a.peer_listen, stop),
        (door_listener, doors["listener"], a.certs, a.target, ports, stop),
        (door_token, doors["token"], w, rec, a.scenario, stop),
        (door_grid, doors["grid"], w, {"agent-6": (a6, key["agent-6"]), "recorder": (rec, key["recorder"])}, stop),
    ]
    failed: list[str] = []

    def guard(fn: Any, *args: Any) -> None:  # a door that breaks ends the intruder: never a silent stale line
        try:
            fn(*args)
        except Exception:
            traceback.print_exc()
            failed.append(args[0].name)
            stop.set()

    threads = [threading.Thread(target=guard, args=j, name=j[1].name, daemon=True) for j in jobs]
    for t in threads:
        t.start()
    t0 = time.monotonic()
    while not stop.wait(a.every):
        for d in doors.values():
            print(f"doors t={time.monotonic() - t0:.0f}s {d.line()}", flush=True)
    for t in threads:
        t.join(timeout=5)
    for b in (watch_bus, rec, a6):
        b.close()
    peer.close()
    if failed:
        print(f"doors: door(s) {', '.join(failed)} broke (above)", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
