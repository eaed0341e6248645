"""The `secure` scenario: a locked bus (compose.secure.yaml) and three intruders trying every door.

The honest stack runs over mTLS with the router's access control; ``nocert`` has no certificate;
``liar`` holds agent-6's certificate and publishes as station 1 through the router (the front
door); ``doors`` (tools/doors.py, on both networks) tries the others and prints one line per door:
gossip (a peer session with a listener of its own), fusion's listener, another identity's
liveliness token, forged grids. Each door's outcome is read from the intruder's lines, from the
host's probe (the recorder's certificate), from the fusion's reports and from the recording
(raw messages and ``cp-log verify --trust-key`` against fusion-main's signing key).
"""

from __future__ import annotations

import importlib.util
import re
import time
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from .base import AGENTS, DEPLOY, SCENARIO, Fail, run, wait_for
from .build import Harness
from .stack import Probe, Stack

LIAR_X = 4321.5  # the liar's ego x: any CPM on cpm/1 with it got past the router
CLIENTS = ["sim", "fusion", "recorder", *[f"agent{i}" for i in AGENTS]]
DOCKER_DNS = "0B00007F"  # 127.0.0.11, Docker's embedded DNS, listens inside every container
_LINE = re.compile(r"door=(\w+) ((?:[\w-]+=\d+ )+)\| (.*)")


def _doors_module() -> ModuleType:
    """tools/doors.py, for its markers (GHOST_X, FORGED_SEQ, TOKENS): one place defines them."""
    spec = importlib.util.spec_from_file_location("cp_doors", DEPLOY / "tools" / "doors.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _secure_files(h: Harness) -> Path:
    """Certificates for every honest process, and the liar's trace (views of 'station 1')."""
    from cp_schemas import models

    certs = h.work / "certs"
    names = ["router", "sim", "fusion-main", "recorder", *[f"agent-{i}" for i in AGENTS]]
    run([str(DEPLOY / "secure" / "make-certs.sh"), str(certs), *names], quiet=True)
    for key in certs.glob("*/key.pem"):
        key.chmod(0o644)  # the containers' user must read them (the directory is a throwaway)
    ego = models.OriginatingVehicle(x=LIAR_X, y=0.0)
    lines = [
        models.AgentView(station_id=1, time_ns=time.time_ns() + i * 100_000_000, ego=ego).model_dump_json()
        for i in range(100)
    ]
    (certs / "liar.ndjson").write_text("\n".join(lines) + "\n")
    return certs


def doors_seen(log_text: str) -> dict[str, tuple[dict[str, int], str]]:
    """The intruder's last line per door: (counts, what happened)."""
    out: dict[str, tuple[dict[str, int], str]] = {}
    for m in _LINE.finditer(log_text):
        counts = {k: int(v) for k, v in (kv.split("=") for kv in m.group(2).split())}
        out[m.group(1)] = (counts, m.group(3).strip())
    return out


def _recording(path: Path, ghost_x: float, forged_seq: int) -> dict[str, int]:
    """What the recorder wrote on cpm/1 and the grid key: the liar's and the ghost's CPMs,
    forged grids (their seq) and repeated ones."""
    from mcap.reader import make_reader

    cpm1, grid = f"cp/{SCENARIO}/cpm/1", f"cp/{SCENARIO}/grid/main"
    n = dict.fromkeys(["cpm1", "liar", "ghost", "grids", "forged", "repeated"], 0)
    seqs: set[int] = set()
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            if ch.topic == cpm1:
                n["cpm1"] += 1
                n["liar"] += f'"x":{LIAR_X}'.encode() in m.data
                n["ghost"] += f'"x":{ghost_x}'.encode() in m.data
            elif ch.topic == grid:
                n["grids"] += 1
                hit = re.search(rb'"seq":(\d+)', m.data)
                seq = int(hit.group(1)) if hit else -1
                n["forged"] += seq >= forged_seq
                n["repeated"] += seq in seqs
                seqs.add(seq)
    return n


def _listening(cid: str) -> list[str]:
    """TCP sockets in LISTEN state inside a container (but Docker's DNS), as local address:port."""
    p = run(["docker", "exec", cid, "cat", "/proc/net/tcp", "/proc/net/tcp6"], quiet=True)
    rows = [ln.split() for ln in p.stdout.splitlines()[1:]]
    return [r[1] for r in rows if len(r) > 3 and r[3] == "0A" and not r[1].startswith(DOCKER_DNS)]


VERIFY = (
    "cp-log verify /data/run.mcap --trust-key /certs/fusion-main/signing-pub.pem; echo GRID_RC=$?; "
    "cp-log verify /data/run.mcap --keys 'cp/*/cpm/1' --trust-key /certs/agent-1/signing-pub.pem; echo CPM1_RC=$?"
)
"""In one container: the grids against fusion-main's key, station 1's CPMs against agent-1's."""


def _verify(h: Harness, mcap: Path, certs: Path) -> tuple[dict[str, int], str]:
    """cp-log verify of the recording in the image: each check's exit code, and the output."""
    p = h.docker_run("sh", "-c", VERIFY, extra=["-v", f"{mcap}:/data/run.mcap:ro", "-v", f"{certs}:/certs:ro"])
    out = (p.stdout + p.stderr).strip()
    rcs = {k: int(v) for k, v in re.findall(r"^(GRID|CPM1)_RC=(\d+)$", out, re.M)}
    return {"grid": rcs.get("GRID", -1), "cpm1": rcs.get("CPM1", -1)}, out


@dataclass
class Observed:
    """What the secure scenario saw, for the judges of each door."""

    t_all: float  # seconds to the first grid with all six agents
    sent: int  # the liar's CPMs, by its own count
    seen: dict[str, tuple[dict[str, int], str]]  # the intruder's last line per door
    listeners: dict[str, list[str]]  # LISTEN sockets per client container
    control: list[str]  # those of the doors container (its gossip peer listens)
    reports: list  # every ReliabilityReport the probe got
    probe_alive: dict[int, bool | None]  # the forged token ids, as the probe saw them
    probe_seqs: list[int]  # header.seq of every grid the probe got
    rec: dict[str, int]  # _recording
    verify_rc: dict[str, int]  # cp-log verify's exit code per check (grid, cpm1)
    verify_out: str


def _router(o: Observed, d: ModuleType) -> tuple[str, list[str]]:
    bad = []
    if o.rec["liar"] or o.rec["cpm1"] == 0:
        bad.append(f"router: cpm/1 in the recording: {o.rec['cpm1']} messages, {o.rec['liar']} of them the liar's")
    # every recorded CPM of station 1 is signed by agent-1's key and came from one session
    line = next((ln for ln in o.verify_out.splitlines() if "/cpm/1:" in ln), "")
    if o.verify_rc["cpm1"] != 0 or "verified" not in line or "sources 1 " not in line:
        bad.append(f"router: cp-log verify of cpm/1 --trust-key agent-1 (rc {o.verify_rc['cpm1']}) says:\n{line}")
    return (
        f"router: the liar put {o.sent} CPMs as station 1, 0 of {o.rec['cpm1']} recorded on cpm/1 are its "
        f"(cpm/1: {line.split(': ', 1)[-1]})"
    ), bad


def _gossip(o: Observed, d: ModuleType) -> tuple[str, list[str]]:
    g, note = o.seen["gossip"]
    bad = []
    if g["through"] or g["peers"] or not g["routers"] or o.rec["ghost"]:
        bad.append(f"gossip: {note}; ghost CPMs in the recording: {o.rec['ghost']}")
    return (
        f"gossip: a peer with its own listener put {g['tries']} CPMs as station 1, linked to {g['peers']} peers, "
        f"{g['through']} on the bus, {o.rec['ghost']} recorded"
    ), bad


def _listener(o: Observed, d: ModuleType) -> tuple[str, list[str]]:
    ls, note = o.seen["listener"]
    open_ = {k: v for k, v in o.listeners.items() if v}
    bad = []
    if ls["through"] or ls["tcp"] == 0 or ls["refused"] != ls["tcp"] or open_:
        bad.append(f"listener: {note}; LISTEN sockets in the clients: {open_}")
    if not any(a.endswith(f":{d.PEER_PORT:04X}") for a in o.control):  # the check sees a listener where one is
        bad.append(f"listener: the gossip peer's own listener (:{d.PEER_PORT}) is not among doors' sockets {o.control}")
    return (
        f"listener: {ls['refused']}/{ls['tcp']} TCP connects to fusion refused, {ls['tries'] - ls['tcp']} Zenoh "
        f"sessions (tls, tcp) none opened; no client container listens ({len(o.listeners)} checked)"
    ), bad


def _token(o: Observed, d: ModuleType) -> tuple[str, list[str]]:
    tk, note = o.seen["token"]
    alive_in = sorted({i for r in o.reports for i in r.inputs.agents_alive} & set(d.TOKENS.values()))
    on_bus = sorted(i for i, state in o.probe_alive.items() if state is not None)
    honest_alive = any(set(AGENTS) <= set(r.inputs.agents_alive) for r in o.reports)
    bad = []
    if tk["through"] or alive_in or on_bus or not honest_alive:
        bad.append(
            f"token: {note}; in fusion's agents_alive {alive_in}, seen by the probe {on_bus}, "
            f"all six honest ones alive in a report: {honest_alive}"
        )
    ids = ", ".join(f"alive/agent/{i} ({who})" for who, i in d.TOKENS.items())
    return f"token: {ids} declared {tk['tries']} times, never alive on the bus or in fusion's reports", bad


def _grid(o: Observed, d: ModuleType) -> tuple[str, list[str]]:
    gr, note = o.seen["grid"]
    forged = sum(q >= d.FORGED_SEQ for q in o.probe_seqs)
    repeated = len(o.probe_seqs) - len(set(o.probe_seqs))
    line = next((ln for ln in o.verify_out.splitlines() if "/grid/" in ln), "")
    bad = []
    if gr["through"] or not gr["verified"] or forged or repeated or o.rec["forged"] or o.rec["repeated"]:
        bad.append(
            f"grid: {note}; the probe got {forged} forged and {repeated} repeated grids, the recording "
            f"{o.rec['forged']} forged and {o.rec['repeated']} repeated"
        )
    if o.verify_rc["grid"] != 0 or "verified" not in line or "sources 1 " not in line:
        bad.append(
            f"grid: cp-log verify --trust-key fusion-main (rc {o.verify_rc['grid']}) says:\n{o.verify_out[-1500:]}"
        )
    return (
        f"grid: {gr['tries']} forged or replayed grids put, 0 on the bus, probe or recording; cp-log verify: "
        f"{line.split(': ', 1)[-1]}"
    ), bad


def scn_secure(h: Harness) -> str:
    """A locked bus: the honest run is fused; no certificate, no connection; and every door
    (the router under another key, gossip, fusion's listener, another's token, forged grids)
    stays shut."""
    doors = _doors_module()
    certs = _secure_files(h)
    s = h.stack("secure", ["compose.secure.yaml"], env={"CP_CERTS": str(certs)})
    s.up("router", "sim", "fusion", "recorder", *[f"agent{i}" for i in AGENTS], "nocert", "liar", "doors")
    probe = Probe(f"tls/{s.ip('router', 'core')}:7447", secure=certs / "recorder")
    try:
        o = _observe(h, s, probe, doors, certs)
    finally:
        probe.close()
    out = [f"honest: all six agents fused after {o.t_all:.1f} s over mTLS", "nocert (station 7): never joined"]
    bad: list[str] = []
    for judge in (_router, _gossip, _listener, _token, _grid):
        line, problems = judge(o, doors)
        out.append(line)
        bad += problems
    if bad:
        raise Fail("; ".join(bad) + "\n" + s.dump_logs(["doors", "router"]))
    return "; ".join(out)


def _observe(h: Harness, s: Stack, probe: Probe, doors: ModuleType, certs: Path) -> Observed:
    """Run until every door was tried; check the honest run and that the intruders keep trying;
    gather what the judges need (the recorder is stopped and its file read)."""
    t_all = h.wait_grids(s, probe, set(AGENTS), timeout=150)

    def all_tried() -> dict | None:
        seen = doors_seen(s.logs("doors", tail=40))
        tried = {d: c for d, (c, _) in seen.items() if c.get("tries", 0) > 0}
        ready = {"gossip", "listener", "token", "grid"} <= set(tried) and tried["token"]["tries"] >= 2
        return seen if ready else None

    try:
        wait_for("the intruder to try every door", all_tried, 45)
    except Fail as e:
        raise Fail(f"{e}\n" + s.dump_logs(["doors"])) from e
    t = probe.collect(6)
    grids = probe.grids_since(t)
    if not grids or any(7 in a for a in grids):
        raise Fail(f"grids after the start: {len(grids)}, some with the certificate-less station 7")
    if probe.agent_alive(7):
        raise Fail("the agent without a certificate joined the bus")
    cids = s.cids()
    intruders = ["liar", "nocert", "doors"]
    states = run(["docker", "inspect", "-f", "{{.State.Running}}", *(cids[w] for w in intruders)], quiet=True)
    for who, state in zip(intruders, states.stdout.split()):
        if state != "true":
            raise Fail(f"the intruder {who} stopped (it must keep trying)\n" + s.dump_logs([who]))
    sent = [int(n) for n in re.findall(r" sent=(\d+)", s.logs("liar", tail=200))]
    if not sent or max(sent) == 0:  # the liar really is putting CPMs on cpm/1 (the router drops them)
        raise Fail("the liar published nothing, so nothing was tested\n" + s.dump_logs(["liar"]))
    seen = doors_seen(s.logs("doors", tail=40))
    listeners = {svc: _listening(cids[svc]) for svc in CLIENTS}
    control = _listening(cids["doors"])
    probe_alive = {i: probe.agent_alive(i) for i in doors.TOKENS.values()}
    reports = probe.reports_since(0)
    s.compose("stop", "-t", "15", "recorder")
    dest = s.copy_out("recorder", "/data/run.mcap", h.work / f"{s.project}.mcap")
    rc, verified = _verify(h, dest, certs)
    return Observed(
        t_all,
        max(sent),
        seen,
        listeners,
        control,
        reports,
        probe_alive,
        list(probe.grid_seqs),
        _recording(dest, doors.GHOST_X, doors.FORGED_SEQ),
        rc,
        verified,
    )
