"""Compact grids on the wire: uint8 probability + zstd, decoded in one place, shown in Foxglove."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np
import pytest

from cp_schemas import codec, grids, keys, models
from sim_bridge.mcap_io import reader
from sim_bridge.mcap_io.writer import LogWriter

T0 = 1_700_000_000_000_000_000


def _grid(a: np.ndarray, encoding: str) -> models.FusedGrid:
    q, c = grids.ENCODINGS[encoding]
    g = grids.grid_from_array(
        a,
        field="occupancy",
        origin_x=-100.0,
        origin_y=-100.0,
        resolution=0.2,
        stamp_ns=T0,
        quantization=q,
        compression=c,
    )
    return models.FusedGrid(header=models.RegionHeader(generation_time_ns=T0, seq=1), grid=g)


def _mostly_unknown(n: int = 1000, seed: int = 0) -> np.ndarray:
    """A fused grid as the roundabout gives it: prior 0.5 outside the agents' disks, free and
    occupied evidence inside."""
    rng = np.random.default_rng(seed)
    p = np.full((n, n), 0.5, dtype=np.float32)
    yy, xx = np.mgrid[0:n, 0:n]
    for cx, cy in rng.uniform(0.2 * n, 0.8 * n, size=(6, 2)):
        disk = (xx - cx) ** 2 + (yy - cy) ** 2 < (0.15 * n) ** 2
        p[disk] = 0.05
    for x, y in rng.uniform(0, n - 20, size=(60, 2)).astype(int):
        p[y : y + 9, x : x + 22] = 0.97
    return p


@pytest.mark.parametrize("encoding", ["float32", "float32+zstd"])
def test_float32_encodings_are_exact(encoding):
    a = np.random.default_rng(1).random((37, 53)).astype(np.float32)
    msg = codec.decode(models.FusedGrid, codec.encode(_grid(a, encoding)))
    np.testing.assert_array_equal(grids.array_from_grid(msg.grid, "occupancy"), a)
    assert msg.grid.row_count == 37 and msg.grid.encoding.compression == grids.ENCODINGS[encoding][1]


@pytest.mark.parametrize("encoding", ["u8", "u8+zstd"])
def test_probability_u8_is_within_its_documented_bound(encoding):
    a = np.concatenate([np.random.default_rng(2).random(5000), [0.0, 0.5, 1.0, 0.001, 0.999]]).astype(np.float32)
    a = a.reshape(5, 1001)
    msg = codec.decode(models.FusedGrid, codec.encode(_grid(a, encoding)))
    back = grids.array_from_grid(msg.grid, "occupancy")
    assert back.dtype == np.float32 and back.shape == a.shape
    err = np.abs(back.astype(np.float64) - a)
    assert err.max() <= grids.PROBABILITY_U8_BOUND + 1e-7
    assert err.max() > grids.PROBABILITY_U8_BOUND * 0.9  # the bound is tight, not loose
    assert back[-1, -5] == 0.0 and back[-1, -4] == 0.5 and back[-1, -3] == 1.0  # prior and ends exact
    assert grids.stored_array(msg.grid).dtype == np.uint8


def test_a_mostly_unknown_1000_grid_costs_kilobytes():
    a = _mostly_unknown()
    today = len(codec.encode(_grid(a, "float32")))
    compact = len(codec.encode(_grid(a, "u8+zstd")))
    assert today > 5_000_000 and compact < 0.05 * today, (today, compact)


def test_grids_without_encoding_still_read():
    """Logs and senders from before ``encoding`` existed: plain foxglove.Grid."""
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    d = json.loads(codec.encode(_grid(a, "float32")))
    del d["grid"]["encoding"]
    msg = codec.decode(models.FusedGrid, json.dumps(d).encode())
    np.testing.assert_array_equal(grids.array_from_grid(msg.grid), a)


def _tampered(**grid_changes) -> bytes:
    d = json.loads(codec.encode(_grid(np.full((40, 40), 0.5, np.float32), "u8+zstd")))
    for k, v in grid_changes.items():
        if k.startswith("encoding."):
            d["grid"]["encoding"][k.split(".", 1)[1]] = v
        else:
            d["grid"][k] = v
    return json.dumps(d).encode()


@pytest.mark.parametrize(
    "changes",
    [
        {"data": base64.b64encode(b"\x28\xb5\x2f\xfd garbage").decode()},  # corrupt zstd frame
        {"encoding.raw_bytes": 1601},  # size lies (short frame)
        {"encoding.raw_bytes": 16 * 4096 * 4096},  # decompression bomb bound
        {"encoding.compression": "none"},  # compressed bytes as cells
        {"encoding.quantization": "probability_float"},  # unknown encoding name
        {"fields": [{"name": "occupancy", "offset": 0, "type": 7}]},  # u8 needs a uint8 field
    ],
)
def test_bad_packing_is_rejected_by_the_codec_with_a_reason(changes):
    with pytest.raises(codec.Rejected) as err:
        codec.decode(models.FusedGrid, _tampered(**changes))
    assert err.value.reason in ("invalid", "bad_enum", "out_of_range")


def _protobuf_grid(data: bytes):
    """Parse with foxglove-sdk's own shipped descriptor (what Foxglove reads)."""
    import foxglove.messages as fm
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet()
    fds.ParseFromString(bytes(fm.Grid.get_schema().data))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    msg = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.Grid"))()
    msg.ParseFromString(data)
    return msg


@pytest.mark.parametrize("encoding", ["u8+zstd", "float32"])
def test_recorder_keeps_each_grid_once_shows_it_in_foxglove_and_replays_the_wire_bytes(tmp_path: Path, encoding):
    a = _mostly_unknown(300)
    payloads = [codec.encode(_grid(np.roll(a, k, axis=1), encoding)) for k in range(3)]
    path = tmp_path / "g.mcap"
    with LogWriter(path) as w:
        for k, payload in enumerate(payloads):
            w.record(keys.grid("s"), payload, T0 + k)
    # on disk: the raw channel holds the message without its cells, the visual channel the cells
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        stored = [
            (ch.topic, ch.message_encoding, sch.name, sch.encoding, m.data)
            for sch, ch, m in make_reader(f).iter_messages()
        ]
    raw = [s for s in stored if s[0] == "cp/s/grid/main"]
    viz = [s for s in stored if s[0] == "viz/s/grid/main"]
    assert len(raw) == len(viz) == 3
    assert all(len(r[4]) < 1000 for r in raw)  # the envelope: header and layout only
    assert {v[1:4] for v in viz} == {("protobuf", "foxglove.Grid", "protobuf")}
    g = _protobuf_grid(viz[0][4])
    assert (g.column_count, g.row_stride, g.pose.position.x, g.cell_size.x) == (300, 300 * g.cell_stride, -100.0, 0.2)
    if encoding == "u8+zstd":
        assert g.fields[0].name == "occupancy" and g.fields[0].type == 1  # UINT8
        cells = np.frombuffer(g.data, dtype=np.uint8).reshape(300, 300)
        np.testing.assert_array_equal(cells, grids.quantize(a, "probability_u8"))
    else:
        np.testing.assert_array_equal(np.frombuffer(g.data, dtype="<f4").reshape(300, 300), a)
    # read back (replay, cp-log, evaluation): the payloads exactly as received
    got = [bytes(lm.message.data) for lm in reader.iter_messages(path) if lm.topic == "cp/s/grid/main"]
    assert got == payloads


def test_a_grid_the_writer_cannot_rebuild_is_stored_whole(tmp_path: Path):
    """A sender with another JSON spelling or zstd level: its bytes are kept as they came."""
    a = _mostly_unknown(200)
    d = json.loads(codec.encode(_grid(a, "u8+zstd")))
    import zstandard

    cells = grids.quantize(a, "probability_u8").tobytes()
    d["grid"]["data"] = base64.b64encode(zstandard.ZstdCompressor(level=19).compress(cells)).decode()
    payload = json.dumps(d, indent=1).encode()
    path = tmp_path / "g.mcap"
    with LogWriter(path) as w:
        w.record(keys.grid("s"), payload, T0)
    got = [bytes(lm.message.data) for lm in reader.iter_messages(path) if lm.topic == "cp/s/grid/main"]
    assert got == [payload]
    msg = codec.decode(models.FusedGrid, got[0])
    assert np.abs(grids.array_from_grid(msg.grid) - a).max() <= grids.PROBABILITY_U8_BOUND + 1e-7


def _run_log(path: Path, steps: int = 120) -> None:
    """A small run in the layout cp-fusion now publishes: float32 fused grids, reports with
    the configuration in the first and every CONFIG_EVERY-th."""
    with LogWriter(path) as w:
        for i in range(steps):
            t = T0 + i * 100_000_000
            fused = _grid(_mostly_unknown(200, seed=i // 10), "float32")
            fused = fused.model_copy(update={"header": models.RegionHeader(generation_time_ns=t, seq=i + 1)})
            w.record(keys.grid("s"), codec.encode(fused), t)
            cfg = json.dumps({"region": "main", "seed": 0, "pad": "x" * 3000}) if i % models.CONFIG_EVERY == 0 else ""
            rep = models.ReliabilityReport(header=models.RegionHeader(generation_time_ns=t, seq=i + 1), config_json=cfg)
            w.record(keys.reliability("s"), codec.encode(rep), t + 1)


def test_chunks_are_compressed_at_the_writers_zstd_level(tmp_path: Path):
    """Same messages, level 3 (the mcap package's fixed default) vs the writer's level: the
    level reaches the chunks (a smaller file), and both read back the same messages."""
    from sim_bridge.mcap_io import writer

    files = {}
    for level in (3, writer.ZSTD_LEVEL):
        path = tmp_path / f"l{level}.mcap"
        with LogWriter(path, zstd_level=level, flush_interval_s=float("inf")) as w:
            for i in range(30):
                g = _grid(_mostly_unknown(300, seed=i), "u8+zstd")
                w.record(keys.grid("s"), codec.encode(g), T0 + i)
        files[level] = path
    assert files[writer.ZSTD_LEVEL].stat().st_size < 0.95 * files[3].stat().st_size
    read = {lv: [bytes(lm.message.data) for lm in reader.iter_messages(p)] for lv, p in files.items()}
    assert read[3] == read[writer.ZSTD_LEVEL] and len(read[3]) == 60
    with pytest.raises(ValueError):
        LogWriter(tmp_path / "bad.mcap", zstd_level=30)


def test_cp_bench_grids_compares_the_same_run_in_both_layouts(tmp_path: Path):
    """today: the first release's layout (float32 grids twice, the configuration in every
    report, its writer settings); compact: as now. Same messages, same grids, same reports."""
    from cp_bench import grids as bench_grids

    src = tmp_path / "run.mcap"
    _run_log(src)
    today, compact, now = tmp_path / "today.mcap", tmp_path / "compact.mcap", tmp_path / "now.mcap"
    sizes = bench_grids.transcode(src, today, compact, now)
    assert len(sizes["FusedGrid"]["today"]) == len(sizes["FusedGrid"]["compact"]) == 120
    for path, with_config in ((today, 120), (compact, 3), (now, 120)):
        ms = [m for _k, m, _l, _p in reader.iter_models(path)]
        reps = [m for m in ms if isinstance(m, models.ReliabilityReport)]
        fused = [m for m in ms if isinstance(m, models.FusedGrid)]
        assert len(reps) == len(fused) == 120
        assert sum(bool(r.config_json) for r in reps) == with_config
        assert len({r.config_json for r in reps if r.config_json}) == 1
        cells = [grids.array_from_grid(g.grid) for g in fused]
        ref = [_mostly_unknown(200, seed=i // 10) for i in range(120)]
        bound = 0.0 if path != compact else grids.PROBABILITY_U8_BOUND + 1e-7
        assert all(np.abs(a - r).max() <= bound for a, r in zip(cells, ref))
    assert compact.stat().st_size < now.stat().st_size < today.stat().st_size
