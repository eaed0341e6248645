"""MCAP files without the bus: schemas, Foxglove layouts, recovery, I/O failures, info."""

from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from cp_schemas import codec, keys, models
from cp_schemas.jsonschema_flat import foxglove_schema
from sim_bridge.mcap_io import grid_store, reader, registry, synth, visuals
from sim_bridge.mcap_io.writer import LogWriter, RecordingError

BIN = Path(sys.executable).parent
T0 = 1_700_000_000_000_000_000


def write_sample_log(path: Path, n: int = 20, **kw) -> list[tuple[str, bytes]]:
    sent = []
    with LogWriter(path, **kw) as w:
        for i in range(n):
            t = T0 + i * 100_000_000
            for key, msg in [
                (keys.cpm("s", 1), synth.cpm(1, i, t)),
                (keys.cpm("s", 2), synth.cpm(2, i, t)),
                (keys.grid("s"), synth.fused_grid(i, t, size=50)),
                (keys.uncertainty("s"), synth.uncertainty_map(i, t, size=50)),
                (keys.truth("s"), synth.truth(i, t)),
                (keys.clock("s"), models.Clock(time_ns=t, wall_time_ns=t, step=i, step_length_s=0.1)),
            ]:
                payload = codec.encode(msg)
                w.record(key, payload, t + 1000)
                sent.append((key, payload))
        w.record(keys.cpm("s", 9), b'{"header": {', T0)
        w.record("cp/s/bogus/kind", b"{}", T0)
    return sent


def test_schemas_in_file_validate_messages(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    sent = write_sample_log(path)
    seen_schemas: dict[str, bytes] = {}
    n = 0
    for lm in reader.iter_messages(path):
        assert lm.schema is not None
        seen_schemas.setdefault(lm.schema.name, lm.schema.data)
        if lm.schema.name == visuals.GRID:  # grid cells: protobuf foxglove.Grid (grid_store)
            assert lm.schema.encoding == lm.channel.message_encoding == "protobuf"
            continue
        assert lm.schema.encoding == "jsonschema"
        assert lm.channel.message_encoding == "json"
        jsonschema.validate(json.loads(lm.message.data), json.loads(lm.schema.data))
        n += 1
    assert n > len(sent)
    # one schema per message type, generated from the pydantic model
    for model in (models.CPM, models.FusedGrid, models.UncertaintyMap, models.GroundTruth, models.Clock):
        assert json.loads(seen_schemas[registry.schema_name(model)]) == foxglove_schema(model)
    for name in (visuals.SCENE_UPDATE, visuals.FRAME_TRANSFORM):
        assert seen_schemas[name] == visuals.schema_bytes(name)
    assert seen_schemas[visuals.GRID] == grid_store.schema_bytes()
    # raw payloads are stored byte for byte, in order
    raw = [(lm.topic, bytes(lm.message.data)) for lm in reader.iter_messages(path) if lm.kind == "raw"]
    assert raw == sent


def test_publish_time_is_generation_stamp_log_time_is_receive(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    write_sample_log(path, n=3)
    for lm in reader.iter_messages(path):
        if lm.kind == "raw":
            msg = codec.decode(registry.model_for_key(lm.topic), lm.message.data)
            assert lm.message.publish_time == registry.stamp_ns(msg)
            assert lm.message.log_time == lm.message.publish_time + 1000


def test_grid_matches_foxglove_layout(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    write_sample_log(path, n=2)
    # foxglove-sdk's own definition of foxglove.Grid (its shipped protobuf descriptor)
    import foxglove.messages as fm

    assert grid_store.schema_bytes() == bytes(fm.Grid.get_schema().data)
    grids = [lm for lm in reader.iter_messages(path) if lm.schema.name == "foxglove.Grid"]
    assert {lm.topic for lm in grids} == {"viz/s/grid/main", "viz/s/uncertainty/main"}
    for lm in grids:
        g = grid_store._grid_class()()
        g.ParseFromString(lm.message.data)
        assert g.timestamp.seconds * 10**9 + g.timestamp.nanos == T0 + int(lm.message.publish_time - T0)
        assert len(g.data) % g.row_stride == 0 and g.row_stride == g.column_count * g.cell_stride
    # the float32 occupancy survives the trip exactly
    fused = synth.fused_grid(0, T0, size=50)
    g0 = grid_store._grid_class()()
    g0.ParseFromString(next(lm.message.data for lm in grids if lm.topic == "viz/s/grid/main"))
    arr = np.frombuffer(g0.data, dtype="<f4").reshape(50, 50)
    np.testing.assert_array_equal(arr, np.frombuffer(fused.grid.raw(), dtype="<f4").reshape(50, 50))
    assert [(f.name, f.offset, f.type) for f in g0.fields] == [("occupancy", 0, 7)]
    assert (g0.pose.position.x, g0.pose.position.y, g0.pose.position.z) == (-100.0, -100.0, 0.0)


def test_scene_update_and_frames_validate() -> None:
    su = json.loads(visuals.schema_bytes(visuals.SCENE_UPDATE))
    ft = json.loads(visuals.schema_bytes(visuals.FRAME_TRANSFORM))
    c = synth.cpm(4, 1, T0)
    msg = visuals.cpm_to_scene_update(c)
    jsonschema.validate(msg, su)
    assert [e["id"] for e in msg["entities"]] == ["agent/4", "agent/4/objects"]
    assert len(msg["entities"][1]["cubes"]) == 30
    jsonschema.validate(visuals.truth_to_scene_update(synth.truth(1, T0)), su)
    tf = visuals.cpm_frame_transform(c)
    jsonschema.validate(tf, ft)
    assert tf["parent_frame_id"] == "map" and tf["child_frame_id"] == "agent/4"


def test_rejected_messages_recorded_and_shown_by_cp_log(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    write_sample_log(path, n=5)
    li = reader.info(path)
    assert li.stream.complete
    assert li.rejected == 2
    assert li.channels["cp/_rejected"].count == 2
    assert li.channels[keys.cpm("s", 1)].count == 5
    assert li.metadata["cp_hybrid.recording.end"]["rejected"] == "2"
    out = subprocess.run([str(BIN / "cp-log"), "info", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "rejected:  2" in out.stdout and "truncated_json" in out.stdout and "unknown_key" in out.stdout
    assert "cp/s/cpm/1" in out.stdout and "foxglove.Grid" in out.stdout
    js = subprocess.run([str(BIN / "cp-log"), "info", "--json", str(path)], capture_output=True, text=True, timeout=60)
    d = json.loads(js.stdout)
    assert d["rejected"] == 2 and d["complete"] is True
    rate = {c["topic"]: c["rate_hz"] for c in d["channels"]}
    assert abs(rate["cp/s/cpm/1"] - 10.0) < 0.01


def test_recover_truncated_file(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    # Small chunks so a truncated tail cuts one chunk only.
    sent = write_sample_log(path, n=40, chunk_size=16 * 1024)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    li = reader.info(cut)
    assert not li.stream.complete
    fixed = tmp_path / "fixed.mcap"
    out = subprocess.run(
        [str(BIN / "cp-record"), "--recover", str(cut), "-o", str(fixed)], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert "salvaged" in out.stdout and "lost" in out.stdout
    fl = reader.info(fixed)
    assert fl.stream.complete and fl.messages > 0
    raw = [(lm.topic, bytes(lm.message.data)) for lm in reader.iter_messages(fixed) if lm.kind == "raw"]
    assert 0 < len(raw) < len(sent)
    assert raw == sent[: len(raw)]  # a prefix, nothing garbled
    # The recovered file is a proper indexed MCAP (summary readable by the seeking reader).
    from mcap.reader import make_reader

    with open(fixed, "rb") as f:
        summ = make_reader(f).get_summary()
        assert summ is not None and summ.statistics.message_count == fl.messages


def test_rotation_by_size(tmp_path: Path) -> None:
    base = tmp_path / "rot.mcap"
    w = LogWriter(base, rotate_bytes=60_000, flush_interval_s=0.0)
    for i in range(60):
        w.record(keys.grid("s"), codec.encode(synth.fused_grid(i, T0 + i, size=40)), T0 + i)
    w.close()
    files = sorted(tmp_path.glob("rot_*.mcap"))
    assert len(files) >= 3 and [str(f) for f in files] == sorted(w.stats.files)
    total = 0
    for f in files:
        li = reader.info(f)
        assert li.stream.complete
        total += li.channels[keys.grid("s")].count
    assert total == 60


def test_unwritable_path_is_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(RecordingError, match="Not a directory"):
        LogWriter(blocker / "run.mcap")
    out = subprocess.run(
        [str(BIN / "cp-record"), "--out", str(blocker / "run.mcap"), "--duration", "1", "--no-multicast"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 3
    assert "Not a directory" in out.stderr and "run.mcap" in out.stderr


def test_disk_full_at_start_is_a_clear_error() -> None:
    with pytest.raises(RecordingError, match="No space left on device"):
        LogWriter("/dev/full")
    out = subprocess.run(
        [str(BIN / "cp-record"), "--out", "/dev/full", "--duration", "1", "--no-multicast"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 3
    assert "No space left on device" in out.stderr


def _limit_file_size() -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # get EFBIG instead of being killed


def test_write_failure_mid_run_stops_with_error(tmp_path: Path) -> None:
    """The file system refuses more data mid-run (here a file size limit: EFBIG, like a full
    disk's ENOSPC): the recorder stops with the reason and a non-zero exit, not silently."""
    path = tmp_path / "big.mcap"
    code = (
        "import sys, time\n"
        "from cp_schemas import codec, keys\n"
        "from sim_bridge.mcap_io import synth\n"
        "from sim_bridge.mcap_io.writer import LogWriter, RecordingError\n"
        f"w = LogWriter({str(path)!r}, flush_interval_s=0.0)\n"
        "try:\n"
        "    for i in range(1000):\n"
        "        w.record(keys.grid('s'), codec.encode(synth.fused_grid(i, i, size=60)), i)\n"
        "    w.close()\n"
        "except RecordingError as e:\n"
        "    print('ERROR', e, file=sys.stderr); sys.exit(3)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, preexec_fn=_limit_file_size
    )
    assert out.returncode == 3, out.stderr
    assert "File too large" in out.stderr and str(path) in out.stderr
    fixed = tmp_path / "fixed.mcap"
    rep = reader.recover(path, fixed)
    assert rep.messages > 0 and reader.info(fixed).stream.complete


def _replay_log(tmp_path: Path) -> Path:
    path = tmp_path / "r.mcap"
    with LogWriter(path) as w:
        for i in range(20):
            t = T0 + i * 50_000_000  # 20 Hz, 1 s
            w.record(keys.cpm("s", 1), codec.encode(synth.cpm(1, i, t, n_objects=2)), t)
            w.record(
                keys.clock("s"),
                codec.encode(models.Clock(time_ns=t, wall_time_ns=t, step=i, step_length_s=0.05)),
                t + 1,
            )
    return path


def test_replay_options(tmp_path: Path) -> None:
    from sim_bridge.mcap_io.replay import replay

    path = _replay_log(tmp_path)
    got: list[tuple[str, float]] = []

    def pub(k: str, p: bytes, attachment: bytes | None) -> None:
        got.append((k, time.monotonic()))

    st = replay(str(path), pub, speed=2.0)
    assert st.published == 40 and [k for k, _ in got][:2] == [keys.cpm("s", 1), keys.clock("s")]
    assert 0.4 < got[-1][1] - got[0][1] < 0.6  # 0.95 s of log at 2x
    assert st.lateness_ms()["p50"] < 5.0
    got.clear()
    st = replay(str(path), pub, as_fast_as_possible=True, keys=["cp/s/clock"])
    assert st.published == 20 and {k for k, _ in got} == {keys.clock("s")}
    assert got[-1][1] - got[0][1] < 0.3
    got.clear()
    st = replay(str(path), pub, as_fast_as_possible=True, start_s=0.5, end_s=0.75)
    assert st.published == 11  # cpm steps 10..15, clock 10..14 (stamped 1 ns later)
    got.clear()
    st = replay(str(path), pub, as_fast_as_possible=True, loops=3, keys=["cp/s/cpm/*"])
    assert st.published == 60 and st.loops == 3
    got.clear()
    st = replay(str(path), pub, speed=4.0, reader="thread", keys=["cp/s/cpm/*"])
    assert st.published == 20 and 0.15 < got[-1][1] - got[0][1] < 0.35


def test_iter_models_for_offline_evaluation(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    write_sample_log(path, n=4)
    got = list(reader.iter_models(path, keys=["cp/s/cpm/*"]))
    assert len(got) == 8 and all(isinstance(m, models.CPM) for _, m, _, _ in got)
    assert [m.header.seq for k, m, _, _ in got if k == keys.cpm("s", 2)] == [0, 1, 2, 3]
    assert all(pt == m.header.generation_time_ns for _, m, _, pt in got)


def test_cp_log_validate(tmp_path: Path) -> None:
    good = tmp_path / "good.mcap"
    write_sample_log(good, n=3)
    out = subprocess.run([str(BIN / "cp-log"), "validate", str(good)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and " 0 invalid" in out.stdout, out.stdout + out.stderr
    bad = tmp_path / "bad.mcap"
    with LogWriter(bad) as w:
        w.write_raw(keys.cpm("s", 1), codec.encode(synth.cpm(1, 0, T0)), T0, T0, models.CPM)
        w.write_raw(keys.cpm("s", 1), b'{"header": 5}', T0 + 1, T0 + 1, models.CPM)
    out = subprocess.run([str(BIN / "cp-log"), "validate", str(bad)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "INVALID cp/s/cpm/1" in out.stdout and "1 invalid" in out.stdout, out.stdout


def test_an_unreadable_signature_record_is_skipped_by_replay_and_verify(tmp_path: Path) -> None:
    """A damaged cp/_attribution record (not base64) costs its message the signature, with a
    warning: cp-replay sends the message unsigned and goes on, cp-log verify calls it unsigned."""
    from cp_schemas import signing
    from sim_bridge.mcap_io import attribution
    from sim_bridge.mcap_io.replay import iter_replay_items

    signing.generate(tmp_path / "k.pem", tmp_path / "k.pub.pem")
    signer = signing.Signer.from_file(tmp_path / "k.pem")
    path, key = tmp_path / "damaged.mcap", keys.cpm("s", 1)
    payloads = [codec.encode(synth.cpm(1, i, 10**9 * (i + 1), n_objects=2)) for i in range(3)]
    with LogWriter(path, visuals=False) as lw:
        for i, p in enumerate(payloads):
            t = 10**9 * (i + 1)
            if i == 1:  # a record whose attachment is not base64
                lw.record(key, p, t)
                bad = attribution.Attribution(key=key, log_time_ns=t, attachment_b64="not base64!")
                lw.write_attribution_bytes(bad.model_dump_json().encode(), t)
            else:
                lw.record(key, p, t, attachment=signer.attachment(key, p))
    items = list(iter_replay_items(str(path)))
    assert [it.payload for it in items] == payloads
    assert [it.attachment is not None for it in items] == [True, False, True]
    verify = subprocess.run(
        [sys.executable, "-m", "sim_bridge.log_cli", "verify", str(path), "--keys", "cp/s/cpm/*"]
        + ["--trust-key", str(tmp_path / "k.pub.pem"), "--each"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert verify.returncode == 1, verify.stdout + verify.stderr
    assert "unreadable cp/_attribution record" in verify.stderr and "Traceback" not in verify.stderr
    assert "2 verified" in verify.stdout and "1 unsigned" in verify.stdout, verify.stdout
