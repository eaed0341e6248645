"""Files that fail loudly and recover well (Why 5): cp-log validate and cp-replay exit non-zero
on damaged input; cp-record --recover skips a damaged chunk and keeps every intact one."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from test_mcap_files import write_sample_log

from cp_schemas import codec, keys, models
from sim_bridge.mcap_io import reader
from sim_bridge.mcap_io.writer import LogWriter

BIN = Path(sys.executable).parent


def _damaged(tmp_path: Path) -> dict[str, Path]:
    good = tmp_path / "good.mcap"
    write_sample_log(good, n=10)
    data = good.read_bytes()
    files = {
        "empty": b"",
        "random": os.urandom(20_000),
        "bad-magic": b"\x89MCAX0\r\n" + data[8:],
        "truncated": data[: len(data) // 2],
    }
    out = {}
    for name, blob in files.items():
        p = tmp_path / f"{name}.mcap"
        p.write_bytes(blob)
        out[name] = p
    return out


@pytest.mark.parametrize("name", ["empty", "random", "bad-magic", "truncated"])
def test_cp_log_validate_and_cp_replay_exit_non_zero_on_damaged_files(tmp_path, router, name):
    path = _damaged(tmp_path)[name]
    v = subprocess.run([str(BIN / "cp-log"), "validate", str(path)], capture_output=True, text=True, timeout=60)
    assert v.returncode == 3, v.stdout + v.stderr  # 3: a damaged file (cp_schemas.errors)
    assert "damaged or incomplete" in v.stdout, v.stdout
    r = subprocess.run(
        [
            str(BIN / "cp-replay"),
            str(path),
            "--as-fast-as-possible",
            "--startup-delay",
            "0",
            "--linger",
            "0",
            "--mode",
            "client",
            "--connect",
            router,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 3, r.stdout + r.stderr
    assert "damaged" in r.stderr or "nothing replayable" in r.stderr, r.stderr


def _log_with_small_chunks(path: Path, n: int = 300) -> list[tuple[str, bytes]]:
    sent = []
    t0 = 1_700_000_000_000_000_000
    with LogWriter(path, chunk_size=8 * 1024, visuals=False) as w:
        for i in range(n):
            t = t0 + i * 10_000_000
            c = models.CPM(
                header=models.Header(station_id=1, generation_time_ns=t, seq=i),
                originating_vehicle=models.OriginatingVehicle(x=float(i), y=0.0),
                objects=[models.PerceivedObject(object_id=j, x=float(j), y=float(i % 50)) for j in range(20)],
            )
            payload = codec.encode(c)
            w.record(keys.cpm("s", 1), payload, t)
            sent.append((keys.cpm("s", 1), payload))
    return sent


def _flip_inside_chunk_at(path: Path, fraction: float) -> Path:
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    target = next(c for c in chunks if c.chunk_start_offset >= fraction * len(data))
    data[target.chunk_start_offset + target.chunk_length // 2] ^= 0x10
    out = path.with_name("flipped.mcap")
    out.write_bytes(bytes(data))
    return out


def _raw(path: Path) -> list[tuple[str, bytes]]:
    return [(lm.topic, bytes(lm.message.data)) for lm in reader.iter_messages(path) if lm.kind == "raw"]


def _is_subsequence(part: list, whole: list) -> bool:
    it = iter(whole)
    return all(x in it for x in part)


def test_recover_skips_one_flipped_chunk_and_keeps_every_other_through_the_index(tmp_path):
    """Why 5: one flipped bit at 30 % made --recover keep only the first 30 %."""
    src = tmp_path / "a.mcap"
    sent = _log_with_small_chunks(src)
    flipped = _flip_inside_chunk_at(src, 0.3)
    v = subprocess.run([str(BIN / "cp-log"), "validate", str(flipped)], capture_output=True, text=True, timeout=60)
    assert v.returncode == 3, v.stdout  # the flip is detected (chunk CRC), not passed as valid
    fixed = tmp_path / "fixed.mcap"
    out = subprocess.run(
        [str(BIN / "cp-record"), "--recover", str(flipped), "-o", str(fixed)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert "1 damaged chunks skipped (through the summary's chunk index)" in out.stdout, out.stdout
    got = _raw(fixed)
    assert _is_subsequence(got, sent) and got[-1] == sent[-1]
    with open(src, "rb") as f:
        per_chunk = len(sent) / len(make_reader(f).get_summary().chunk_indexes)
    assert len(sent) - len(got) <= 2 * per_chunk, (len(sent), len(got), per_chunk)


def test_recover_without_a_summary_resyncs_at_the_next_intact_chunk(tmp_path):
    """A recorder killed mid-write leaves no summary; a damaged chunk before the cut must still
    cost only itself."""
    src = tmp_path / "a.mcap"
    sent = _log_with_small_chunks(src)
    flipped = _flip_inside_chunk_at(src, 0.3)
    data = flipped.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.9)])  # no footer, no summary
    fixed = tmp_path / "fixed.mcap"
    rep = reader.recover(cut, fixed)
    assert rep.salvage.chunks_bad >= 1 and not rep.salvage.indexed, rep.summary()
    got = _raw(fixed)
    assert _is_subsequence(got, sent)
    assert len(got) > 0.7 * len(sent), (len(got), len(sent), rep.summary())
    assert reader.info(fixed).stream.complete
