"""Record and replay over a real Zenoh router on loopback, with real processes."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest

from cp_schemas import codec, keys, models
from cp_schemas.bus import Bus, BusConfig
from sim_bridge.mcap_io import reader, synth
from sim_bridge.mcap_io.writer import LogWriter
from sim_bridge.processes import Proc, bus_args

BIN = Path(sys.executable).parent
SC = "mcaptest"


def start_recorder(endpoint: str, out: Path, *extra: str) -> Proc:
    rec = Proc(
        [
            str(BIN / "cp-record"),
            "--out",
            str(out),
            "--keys",
            f"cp/{SC}/**",
            "--status-every",
            "0",
            *bus_args(endpoint),
            *extra,
        ]
    )
    assert rec.wait_for("recording", 20), rec.stderr
    time.sleep(1.5)  # let the subscription reach the router
    return rec


def raw_messages(path: Path) -> list[tuple[str, bytes, int, int]]:
    return [
        (lm.topic, bytes(lm.message.data), lm.message.log_time, lm.message.publish_time)
        for lm in reader.iter_messages(path)
        if lm.kind == "raw"
    ]


def traffic(n_steps: int = 15) -> list[tuple[str, models.Strict]]:
    out = []
    t0 = time.time_ns()
    for i in range(n_steps):
        t = t0 + i * 50_000_000
        out.append((keys.clock(SC), models.Clock(time_ns=t, wall_time_ns=t, step=i, step_length_s=0.05)))
        for sid in (1, 2, 3):
            out.append((keys.cpm(SC, sid), synth.cpm(sid, i, t, n_objects=10)))
        out.append((keys.truth(SC), synth.truth(i, t, n=5)))
        if i % 3 == 0:
            out.append((keys.grid(SC), synth.fused_grid(i, t, size=60)))
            out.append((keys.uncertainty(SC), synth.uncertainty_map(i, t, size=60)))
    return out


@pytest.fixture
def pub(router: str):
    b = Bus(BusConfig(mode="client", connect=[router]))
    yield b
    b.close()


def test_record_replay_record_is_identical(router: str, pub: Bus, tmp_path: Path) -> None:
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    rec = start_recorder(router, first)
    sent = traffic()
    for key, msg in sent:
        pub.publish(key, msg, large=True)
        time.sleep(0.01)
    time.sleep(0.5)
    assert rec.stop() == 0, rec.stderr
    a = raw_messages(first)
    assert [(k, p) for k, p, _, _ in a] == [(k, codec.encode(m)) for k, m in sent]

    rec2 = start_recorder(router, second)
    rep = Proc([str(BIN / "cp-replay"), str(first), "--startup-delay", "1.0", *bus_args(router)])
    assert rep.wait(60) == 0, rep.stderr
    assert f"published {len(a)} messages" in rep.stderr, rep.stderr
    time.sleep(0.5)
    assert rec2.stop() == 0, rec2.stderr
    b = raw_messages(second)
    # same messages, same order, same payloads, same generation stamps
    assert [(k, p, pt) for k, p, _, pt in b] == [(k, p, pt) for k, p, _, pt in a]
    # and paced on the original timing, not sent at once (how closely each message keeps its
    # deadline is measured by cp-bench mcap's replay lateness, not here: arrival times at a
    # recorder on a loaded machine carry its scheduling as well)
    span_a, span_b = (a[-1][2] - a[0][2]) / 1e9, (b[-1][2] - b[0][2]) / 1e9
    assert abs(span_a - span_b) < 0.1, (span_a, span_b)
    # the visual channels were not replayed onto the bus, but the second recorder made them anew
    info = reader.info(second)
    assert not any(t.startswith("viz/") for t in info.channels if info.channels[t].kind == "raw")
    assert info.channels[f"viz/{SC}/grid/main"].count == 5


def test_sigkill_then_recover_loses_at_most_last_second(router: str, pub: Bus, tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    rec = start_recorder(router, path)
    sent_at: list[tuple[int, float]] = []  # (seq, monotonic send time)
    t_end = time.monotonic() + 4.0
    seq = 0
    t0 = time.time_ns()
    while time.monotonic() < t_end:
        # Block (not drop) under congestion: this test is about the recorder, not transport loss.
        pub.publish(keys.cpm(SC, 5), synth.cpm(5, seq, t0 + seq * 10_000_000, n_objects=20), large=True)
        sent_at.append((seq, time.monotonic()))
        seq += 1
        if seq % 50 == 0:
            pub.publish(keys.grid(SC), synth.fused_grid(seq, t0 + seq, size=100), large=True)
        time.sleep(0.01)
    rec.p.send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    rec.p.wait(10)
    assert rec.p.returncode == -signal.SIGKILL

    fixed = tmp_path / "fixed.mcap"
    out = Proc([str(BIN / "cp-record"), "--recover", str(path), "-o", str(fixed)])
    assert out.wait(60) == 0, out.stderr
    assert "salvaged" in out.stdout
    info = reader.info(fixed)
    assert info.stream.complete
    got = {codec.decode(models.CPM, p).header.seq for k, p, _, _ in raw_messages(fixed) if k == keys.cpm(SC, 5)}
    must_have = {s for s, t in sent_at if t <= t_kill - 1.0}
    assert len(must_have) > 200
    missing = must_have - got
    assert not missing, f"{len(missing)} messages older than 1 s lost: {sorted(missing)[:10]}"
    assert len(got) <= len(sent_at)


def test_replay_skips_malformed_message(router: str, tmp_path: Path) -> None:
    src, out = tmp_path / "with_bad.mcap", tmp_path / "out.mcap"
    t0 = time.time_ns()
    good = []
    with LogWriter(src) as w:
        for i in range(10):
            t = t0 + i * 20_000_000
            payload = codec.encode(synth.cpm(1, i, t, n_objects=3))
            w.write_raw(keys.cpm(SC, 1), payload, t, t, models.CPM)
            good.append(payload)
            if i == 4:  # a corrupt message on a raw channel (e.g. a log edited or damaged by hand)
                w.write_raw(keys.cpm(SC, 1), b'{"header": {"station_id": "x"', t + 1, t + 1, models.CPM)
    rec = start_recorder(router, out)
    rep = Proc([str(BIN / "cp-replay"), str(src), "--startup-delay", "1.0", *bus_args(router)])
    assert rep.wait(60) == 0, rep.stderr
    assert "skipping malformed message on cp/mcaptest/cpm/1" in rep.stderr
    assert "published 10 messages (1 malformed skipped" in rep.stderr
    time.sleep(0.5)
    assert rec.stop() == 0
    assert [p for _, p, _, _ in raw_messages(out)] == good
    assert reader.info(out).rejected == 0


def _limit_file_size() -> None:
    import resource

    # room for a few chunks of the test's grids (a quarter second of them is ~1 MB compressed:
    # chunks close by time), then the file system refuses more
    resource.setrlimit(resource.RLIMIT_FSIZE, (3_000_000, 3_000_000))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of being killed


def test_recorder_stops_with_error_when_disk_refuses_data(router: str, pub: Bus, tmp_path: Path) -> None:
    """The file system refuses more data mid-run (a file size limit: EFBIG, the same path as a
    full disk's ENOSPC): cp-record stops with the file and the reason, exit code 3."""
    path = tmp_path / "full.mcap"
    rec = Proc(
        [str(BIN / "cp-record"), "--out", str(path), "--keys", f"cp/{SC}/**", "--status-every", "0", *bus_args(router)],
        preexec_fn=_limit_file_size,
    )
    assert rec.wait_for("recording", 20), rec.stderr
    time.sleep(1.5)
    t0 = time.time_ns()
    for i in range(400):
        if rec.p.poll() is not None:
            break
        pub.publish(keys.grid(SC), synth.fused_grid(i, t0 + i, size=100), large=True)
        time.sleep(0.01)
    assert rec.wait(30) == 3, rec.stderr
    assert "recording stopped" in rec.stderr and "File too large" in rec.stderr and str(path) in rec.stderr
    fixed = tmp_path / "fixed.mcap"
    assert reader.recover(path, fixed).messages > 0
