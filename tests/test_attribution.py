"""Every message attributable, on an open bus (a real router on loopback): cp-fusion signs its
outputs, forged grids (unsigned, signed with another key, a real signature on changed bytes)
are told apart by a consumer that requires signatures, by cp-listen and by cp-log verify on
cp-record's log; and a second session publishing on an honest station's key is counted and
fused as neither, the honest station never excluded by screening."""

from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

from conftest import console
from helpers import samples
from helpers.hostile import Outputs, cpm_at, start_fusion

from cp_schemas import keys, models, signing
from cp_schemas.bus import Bus, BusConfig
from cp_schemas.sources import SourceTracker
from sim_bridge.mcap_io import reader

FORGED = 5  # grids of each kind of forgery


def test_signatures_tell_each_forgery_by_its_kind(tmp_path: Path) -> None:
    key, other = tmp_path / "fusion.pem", tmp_path / "other.pem"
    signing.generate(key, tmp_path / "fusion.pub.pem")
    signing.generate(other)
    v = signing.Verifier.from_files([tmp_path / "fusion.pub.pem"])
    s = signing.Signer.from_file(key)
    att = s.attachment("cp/a/grid/main", b"{}")
    assert v.check("cp/a/grid/main", b"{}", att).status == signing.Status.VERIFIED
    assert v.check("cp/a/grid/main", b"{ }", att).label == "bad_signature:mismatch"
    assert v.check("cp/a/grid/east", b"{}", att).label == "bad_signature:mismatch"  # the key is signed too
    forged = signing.Signer.from_file(other).attachment("cp/a/grid/main", b"{}")
    assert v.check("cp/a/grid/main", b"{}", forged).label == "bad_signature:unknown_key"
    assert v.check("cp/a/grid/main", b"{}", None).label == "unsigned"
    assert v.check("cp/a/grid/main", b"{}", att[:-1]).label == "bad_signature:malformed"


def test_a_second_source_on_a_key_is_a_duplicate_until_one_is_quiet_for_a_second() -> None:
    t = SourceTracker()
    assert not t.heard(1, "honest", 0.0)
    assert t.heard(1, "replayer", 0.05)  # its first CPM
    assert t.heard(1, "honest", 0.9)
    assert t.conflicted(0.9) == [1]
    assert not t.heard(1, "honest", 1.2)  # the replayer silent for 1.15 s
    assert t.conflicted(1.2) == []


def _forge(bus: Bus, scen: str, outputs: list[tuple[bytes, bytes | None]], other: signing.Signer) -> None:
    """FORGED grids of each kind: unsigned, signed with another key, a real signature on
    changed bytes. Each keeps a real grid's header and changes its content."""
    k = keys.grid(scen, "main")
    for payload, att in outputs[:FORGED]:
        g = models.FusedGrid.model_validate_json(payload)
        body = g.model_copy(update={"tracking": "predict" if g.tracking == "reset" else "reset"}).model_dump_json()
        bus.session.put(k, body.encode())
        bus.session.put(k, body.encode(), attachment=other.attachment(k, body.encode()))
        bus.session.put(k, body.encode(), attachment=att)


def test_forged_grids_are_refused_shown_and_flagged(procs, router, bus, tmp_path: Path) -> None:
    scen = "signed"
    key, pub = tmp_path / "fusion.pem", tmp_path / "fusion.pub.pem"
    signing.generate(key, pub)
    signing.generate(tmp_path / "other.pem")
    other = signing.Signer.from_file(tmp_path / "other.pem")
    verifier = signing.Verifier.from_files([pub])
    strict = bus.subscribe(keys.grid(scen, "main"), verifier=verifier, require_signed=True)
    raw = bus.subscribe(keys.grid(scen, "main"), decode=False)
    log = tmp_path / "run.mcap"
    common = ("--connect", router, "--mode", "client")
    rec = procs.start(
        console("cp-record"), *common, "--scenario", scen, "--out", str(log), "--trust-key", str(pub), name="rec"
    )
    listen = procs.start(console("cp-listen"), *common, keys.grid(scen, "main"), "--trust-key", str(pub), name="listen")
    procs.wait_output(rec, "recording")
    fusion = start_fusion(procs, console, router, scen, "--signing-key", str(key))
    outputs: list[tuple[bytes, bytes | None]] = []
    deadline = time.monotonic() + 30
    while len(outputs) < FORGED + 3 and time.monotonic() < deadline:  # the recorder and listener hear them too
        r = raw.get(timeout=0.5)
        if r is not None:
            outputs.append((r.payload, r.attachment))
    assert len(outputs) >= FORGED, "cp-fusion published no grids"
    _forge(bus, scen, outputs, other)
    got: list[models.FusedGrid] = []
    while len(strict.rejects.last) < 3 * FORGED or len(got) < FORGED + 5:
        r = strict.get(timeout=10)
        assert r is not None, f"the consumer stalled: {strict.rejects.snapshot()}"
        if r.ok:
            got.append(r.msg)
    assert strict.rejects.snapshot() == {
        "unsigned:attachment": FORGED,
        "bad_signature:unknown_key:attachment": FORGED,
        "bad_signature:mismatch:attachment": FORGED,
    }
    assert all(isinstance(g, models.FusedGrid) for g in got)
    listen_out = procs.wait_output(listen, lambda out: out.count("sig=bad_signature:mismatch") == FORGED)
    assert listen_out.count("sig=unsigned") == FORGED
    assert listen_out.count("sig=bad_signature:unknown_key") == FORGED
    assert listen_out.count("sig=verified") >= FORGED  # the grids taken before the forgeries
    rec.terminate()
    rec.wait(timeout=20)
    verify = subprocess.run(
        [console("cp-log"), "verify", str(log), "--trust-key", str(pub)], capture_output=True, text=True, timeout=120
    )
    assert verify.returncode == 1, verify.stdout + verify.stderr
    lines = verify.stdout.splitlines()
    assert sum(line.startswith("unsigned ") for line in lines) == FORGED, verify.stdout
    assert sum(line.startswith("bad_signature:unknown_key ") for line in lines) == FORGED
    assert sum(line.startswith("bad_signature:mismatch ") for line in lines) == FORGED
    assert f"{FORGED} bad_signature:mismatch, {FORGED} bad_signature:unknown_key, {FORGED} unsigned" in verify.stdout
    assert "sources 2" in verify.stdout  # the fusion's session and the forger's
    # every report is signed: only the grid key was forged
    assert f"{keys.reliability(scen, 'main')}: " in verify.stdout
    report_line = next(line for line in lines if keys.reliability(scen, "main") in line)
    assert "unsigned" not in report_line and "bad_signature" not in report_line
    # replayed, the log's grids carry their recorded signatures: the same consumer takes every
    # genuine one and refuses the same forgeries, as it did live
    fusion.terminate()
    fusion.wait(timeout=20)
    strict.drain()
    before = strict.rejects.snapshot()
    recorded = sum(c.count for c in reader.info(log).channels.values() if c.topic == keys.grid(scen, "main"))
    replay = procs.start(
        console("cp-replay"),
        str(log),
        *common,
        "--keys",
        keys.grid(scen, "main"),
        "--as-fast-as-possible",
        name="replay",
    )
    assert replay.wait(timeout=60) == 0, procs.output(replay)
    replayed, deadline = 0, time.monotonic() + 30
    while (
        time.monotonic() < deadline
        and replayed + sum(strict.rejects.snapshot().values()) - sum(before.values()) < recorded
    ):  # every recorded grid, taken or refused (a loaded machine delivers late)
        r = strict.get(timeout=0.5)
        replayed += r is not None and r.ok
    while (r := strict.get(timeout=0.5)) is not None:  # and nothing more
        replayed += r.ok
    again = {k: n - before.get(k, 0) for k, n in strict.rejects.snapshot().items()}
    assert again == dict.fromkeys(before, FORGED), again
    assert replayed == recorded - 3 * FORGED, (replayed, recorded)


def _publish(bus: Bus, scen: str, cpms: list[models.CPM], stop: threading.Event, period_s: float = 0.05) -> None:
    seq = 0
    while not stop.wait(period_s):
        seq += 1
        c = cpm_at(1, seq, time.time_ns(), objects=[(5.0, 5.0)])  # parked: its position is fixed
        cpms.append(c)
        bus.publish(keys.cpm(scen, 1), c)


def test_a_replayer_on_an_honest_key_is_counted_and_fused_as_no_one(procs, router, bus) -> None:
    scen = "dupsrc"
    out = Outputs(bus, scen)
    start_fusion(procs, console, router, scen, "--screening")
    honest_bus = Bus(BusConfig(mode="client", connect=[router]))
    attacker = Bus(BusConfig(mode="client", connect=[router]))
    stop = threading.Event()
    sent: list[models.CPM] = []
    try:
        honest_bus.declare_alive(scen, "agent", 1)
        th = threading.Thread(target=_publish, args=(honest_bus, scen, sent, stop), daemon=True)
        th.start()
        out.wait_report(lambda r: any(a.station_id == 1 for a in r.agents), "station 1 was never fused")
        replayed = 0
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:  # 2 s of the honest CPMs of 1 s earlier, stamped just after the honest ones
            old = sent[max(0, len(sent) - 20)]
            latest = sent[-1].header
            forged = old.model_copy(
                update={
                    "header": latest.model_copy(
                        update={"seq": latest.seq + 1, "generation_time_ns": time.time_ns() + 1_000_000}
                    ),
                    "objects": [models.PerceivedObject(object_id=9, x=-20.0, y=-20.0)],
                }
            )
            attacker.publish(keys.cpm(scen, 1), forged)
            replayed += 1
            time.sleep(0.05)
        attacker.close()
        out.wait_report(
            lambda r: r.inputs.duplicate_source_stations == [] and any(a.station_id == 1 for a in r.agents),
            "station 1 was not fused again after the replayer stopped",
        )
    finally:
        stop.set()
        honest_bus.close()
    reports = out.report_msgs
    last = reports[-1].inputs
    assert last.duplicate_source >= replayed, (last.duplicate_source, replayed)
    during = [r for r in reports if 1 in r.inputs.duplicate_source_stations]
    assert during, "no report named station 1 as heard from two sources"
    assert all(a.station_id != 1 for r in during for a in r.agents), "a source of station 1 was fused meanwhile"
    assert not any(a.excluded for r in reports for a in r.agents if a.station_id == 1), (
        "the honest station was excluded"
    )


def test_an_agent_signs_its_cpms_and_names_its_session(procs, router, bus, tmp_path: Path) -> None:
    key, pub = tmp_path / "agent-4.pem", tmp_path / "agent-4.pub.pem"
    signing.generate(key, pub)
    cpms = bus.subscribe(keys.cpm("signedcpm", 4), verifier=signing.Verifier.from_files([pub]), require_signed=True)
    agent = procs.start(
        console("cp-agent"),
        *("--scenario", "signedcpm", "--station-id", "4", "--connect", router, "--mode", "client"),
        *("--source", "replay-file", str(samples.view_trace(tmp_path / "trace.ndjson")), "--signing-key", str(key)),
        name="agent",
    )
    got = []
    while len(got) < 5:
        r = cpms.get(timeout=20)
        assert r is not None, procs.output(agent) + f"\nrefused: {cpms.rejects.snapshot()}"
        got.append(r)
    assert all(r.ok and r.signature == "verified" for r in got), cpms.rejects.snapshot()
    assert {r.source for r in got} != {""}, "the agent's CPMs name no session"
    assert len({r.source for r in got}) == 1
    assert "signing CPMs with key" in procs.output(agent)
