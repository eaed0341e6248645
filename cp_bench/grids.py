"""``cp-bench grids``: grid bytes on the wire and recording size, today's layout vs compact.

    cp-bench grids [--duration 20] [--grid-size 1000] [--resolution 0.2] [--mcap RUN.mcap]

One demo run (``cp-demo``: SUMO roundabout, 6 agents, ``--grid-encoding float32`` so the log
holds the exact float32 fusion output), or a given log of such a run, is written twice with
the recorder's writer (``LogWriter``), its chunks closed every 0.25 s of log time as in a
live recording:

* **today**: as the first release recorded it. Every grid as the first release put it on the
  wire -- foxglove.Grid with float32 occupancy, uint8 uncertainty and truth masks,
  uncompressed base64, no ``encoding`` -- stored twice: the raw message, plus a JSON
  foxglove.Grid copy on the visual channel; every reliability report with the server's
  configuration in it; 256 KiB chunks at zstd level 3 (``writer.FIRST_RELEASE``);
* **compact**: as ``cp-fusion``, ``cp-sim`` and ``cp-record`` now do it by default -- occupancy
  ``probability_u8`` + zstd, masks zstd (``cp_schemas.grids``), stored once (``grid_store``:
  cells in a protobuf foxglove.Grid, the rest on the raw channel); the configuration in
  every 50th report; chunks closed by time at zstd level 9 (``writer.LogWriter``'s defaults).

Both are exact functions of the same float32 grids and reports, so they describe the same
run. Printed: bytes per message on the wire (mean, max) per grid kind and their ratio, both
file sizes and their ratio, and (``--breakdown``) what each channel costs in each file. The
other messages (CPMs, ground truth, views, clock) are written unchanged into both.
"""

from __future__ import annotations

import argparse
import io
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from cp_schemas import codec, grids, models
from cp_schemas.errors import ConfigurationError, Unavailable
from sim_bridge.mcap_io import reader, registry, visuals
from sim_bridge.mcap_io.writer import CHUNK_BYTES, FIRST_RELEASE, ZSTD_LEVEL, LogWriter, chunk_zstd_level

GRID_MODELS = (models.FusedGrid, models.UncertaintyMap, models.TruthGrid)
FLUSH_S = 0.25  # cp-record's default --flush-s: chunks close at least this often
NEVER = float("inf")  # no wall-clock flushes while transcoding: only FLUSH_S of log time


def _regrid(msg, quantization: grids.Quantization, compression: grids.Compression, legacy: bool) -> bytes:
    """``msg`` with its grid re-encoded; ``legacy``: exactly the first release's bytes."""
    g = msg.grid
    values = grids.array_from_grid(g)
    new = grids.grid_from_array(
        values,
        field=g.fields[0].name,
        origin_x=g.pose.position.x,
        origin_y=g.pose.position.y,
        resolution=g.cell_size.x,
        stamp_ns=g.timestamp.to_ns(),
        frame_id=g.frame_id,
        quantization=quantization,
        compression=compression,
    )
    out = msg.model_copy(update={"grid": new})
    if legacy:
        return out.model_dump_json(exclude={"grid": {"encoding"}}).encode()
    return codec.encode(out)


class _Both:
    """Today's layout into two writers (the first release's settings, and the current ones)."""

    def __init__(self, *writers: LogWriter) -> None:
        self.writers = writers

    def __getattr__(self, name: str):
        def each(*args, **kwargs) -> None:
            for w in self.writers:
                getattr(w, name)(*args, **kwargs)

        return each


def write_as_first_release(w: LogWriter | _Both, key: str, payload: bytes, log_time: int) -> None:
    """A plain grid message as the first release's recorder wrote it: raw + JSON foxglove.Grid."""
    model = registry.model_for_key(key)
    assert model in GRID_MODELS, key
    msg = codec.decode(model, payload)
    assert isinstance(msg, GRID_MODELS)
    publish = registry.stamp_ns(msg)
    w.write_raw(key, payload, log_time, publish, type(msg))
    w.write_visual(
        registry.viz_topics(key)["grid"],
        visuals.GRID,
        msg.grid.model_dump(mode="json", exclude={"encoding"}),
        log_time,
        publish,
    )


def _reports(payload: bytes, model, seen: dict[str, tuple[str, int]]) -> tuple[bytes, bytes]:
    """A reliability report as the first release sent it (the server's configuration in each)
    and as the server sends it now (in the first and every ``CONFIG_EVERY``-th of a region);
    ``seen``: per region, the latest configuration and the reports so far. Others: unchanged."""
    if model is not models.ReliabilityReport:
        return payload, payload
    msg = codec.decode(model, payload)
    assert isinstance(msg, models.ReliabilityReport)
    config, n = seen.get(msg.header.region, ("", 0))
    config = msg.config_json or config
    seen[msg.header.region] = (config, n + 1)
    now = config if n % models.CONFIG_EVERY == 0 else ""

    def spelt(cfg: str) -> bytes:
        return payload if cfg == msg.config_json else codec.encode(msg.model_copy(update={"config_json": cfg}))

    return spelt(config), spelt(now)


def _grids(msg, src: Path) -> tuple[bytes, bytes]:
    """A grid message in today's layout and in the compact one."""
    quantization: grids.Quantization = "none"
    if isinstance(msg, models.FusedGrid):
        if msg.grid.encoding.quantization != "none" or msg.grid.fields[0].type != models.NumericType.FLOAT32:
            raise ConfigurationError(
                f"{src} holds quantised fused grids; record the run with "
                "cp-fusion --grid-encoding float32 so both layouts are exact"
            )
        quantization = "probability_u8"
    return _regrid(msg, "none", "none", legacy=True), _regrid(msg, quantization, "zstd", legacy=False)


def transcode(src: Path, today: Path, compact: Path, today_now: Path) -> dict[str, dict[str, list[int]]]:
    """Write ``src``'s raw messages into ``today`` and ``compact`` (and ``today_now``: today's
    layout with the current writer settings); per grid kind, the payload sizes of each:
    {kind: {"today": [...], "compact": [...]}}."""
    sizes: dict[str, dict[str, list[int]]] = defaultdict(lambda: {"today": [], "compact": []})
    flushed_at = 0
    seen: dict[str, tuple[str, int]] = {}
    with (
        LogWriter(today, flush_interval_s=NEVER, **FIRST_RELEASE) as w_first,  # type: ignore[arg-type]
        LogWriter(today_now, flush_interval_s=NEVER) as w_now,
        LogWriter(compact, flush_interval_s=NEVER) as w_compact,
    ):
        w_today = _Both(w_first, w_now)
        for lm in reader.iter_messages(src):
            if lm.kind != registry.KIND_RAW:
                continue
            if lm.message.log_time - flushed_at >= FLUSH_S * 1e9:
                flushed_at = lm.message.log_time  # chunks close as in a live recording
                w_today.flush()
                w_compact.flush()
            payload = bytes(lm.message.data)
            model = registry.model_for_key(lm.topic)
            if model not in GRID_MODELS:
                old, new = _reports(payload, model, seen)
                w_today.record(lm.topic, old, lm.message.log_time)
                w_compact.record(lm.topic, new, lm.message.log_time)
                continue
            msg = codec.decode(model, payload)
            old, new = _grids(msg, src)
            kind = model.__name__
            sizes[kind]["today"].append(len(old))
            sizes[kind]["compact"].append(len(new))
            write_as_first_release(w_today, lm.topic, old, lm.message.log_time)
            w_compact.record(lm.topic, new, lm.message.log_time)
    return dict(sizes)


def run_demo(out: Path, duration: float, grid_size: int, resolution: float) -> Path:
    cmd = [
        str(Path(sys.executable).parent / "cp-demo"),
        "--duration",
        str(duration),
        "--grid-size",
        str(grid_size),
        "--resolution",
        str(resolution),
        "--grid-encoding",
        "float32",
        "--out",
        str(out),
        "--log-level",
        "WARNING",
    ]
    print("running: cp-demo " + " ".join(cmd[1:]), flush=True)
    res = subprocess.run(cmd, stdout=subprocess.DEVNULL)
    if res.returncode != 0:
        raise Unavailable(f"cp-demo failed (exit {res.returncode}); logs in {out / 'logs'}")
    return out / "run.mcap"


def _kb(n: float) -> str:
    return f"{n / 1000:,.1f} kB"


def report(sizes: dict[str, dict[str, list[int]]], today: Path, compact: Path, today_now: Path) -> None:
    print("\nbytes per message on the wire (payload), today's layout vs compact:")
    print("| message | count | today mean | today max | compact mean | compact max | compact / today |")
    print("|---|---|---|---|---|---|---|")
    for kind, s in sorted(sizes.items()):
        t, c = statistics.mean(s["today"]), statistics.mean(s["compact"])
        print(
            f"| {kind} | {len(s['today'])} | {_kb(t)} | {_kb(max(s['today']))} | {_kb(c)} | "
            f"{_kb(max(s['compact']))} | {100 * c / t:.2f} % |"
        )
    st, sc = os.path.getsize(today), os.path.getsize(compact)
    print(f"\nrecording: today {st / 1e6:,.2f} MB, compact {sc / 1e6:,.2f} MB: compact / today = {100 * sc / st:.1f} %")
    sn = os.path.getsize(today_now)
    print(
        f"(today's layout with the current writer settings: {sn / 1e6:,.2f} MB; "
        f"compact / that = {100 * sc / sn:.1f} %: the layout's share of the saving)"
    )


def _group(topic: str) -> str:
    return re.sub(r"/(cpm|view)/\d+.*$", r"/\1/*", topic)


def breakdown(path: Path, chunk_size: int, level: int) -> dict[str, tuple[int, int]]:
    """Per channel (the CPM and view channels of all stations together): its messages, and the
    bytes of a log holding that channel alone, written as ``path`` was (same chunk size and
    zstd level, chunks closed every ``FLUSH_S`` of log time)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    by: dict[str, list] = defaultdict(list)
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            by[_group(channel.topic)].append((schema, channel, message))
    out: dict[str, tuple[int, int]] = {}
    for group, msgs in by.items():
        buf = io.BytesIO()
        with chunk_zstd_level(level):
            w = Writer(buf, chunk_size=chunk_size, compression=CompressionType.ZSTD)
            w.start("", "")
            ids: dict[int, int] = {}
            flushed_at = msgs[0][2].log_time
            for schema, channel, m in msgs:
                if m.log_time - flushed_at >= FLUSH_S * 1e9:
                    flushed_at = m.log_time
                    w.flush()
                if channel.id not in ids:
                    sid = w.register_schema(schema.name, schema.encoding, schema.data)
                    ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid, channel.metadata)
                w.add_message(ids[channel.id], m.log_time, m.data, m.publish_time)
            w.finish()
        out[group] = (len(msgs), len(buf.getvalue()))
    return out


def writer_cpu(compact: Path, out: Path) -> None:
    """The recorder's writer CPU for this run's compact messages: chunks at zstd level 3 (the
    first release) and at the writer's level, process time beside the log's duration."""
    msgs = [(lm.topic, bytes(lm.message.data), lm.message.log_time) for lm in reader.iter_messages(compact)]
    msgs = [m for m in msgs if registry.model_for_key(m[0]) is not None]
    span = (msgs[-1][2] - msgs[0][2]) / 1e9
    for level in (FIRST_RELEASE["zstd_level"], ZSTD_LEVEL):
        t0, flushed_at = time.process_time(), msgs[0][2]
        with LogWriter(out, flush_interval_s=NEVER, zstd_level=level) as w:
            for key, payload, log_time in msgs:
                if log_time - flushed_at >= FLUSH_S * 1e9:
                    flushed_at = log_time
                    w.flush()
                w.record(key, payload, log_time)
        cpu = time.process_time() - t0
        print(
            f"writer at zstd level {level}: {cpu:.2f} s CPU for {span:.1f} s of log ({100 * cpu / span:.1f} % of a core), "
            f"{os.path.getsize(out) / 1e6:.2f} MB"
        )


def report_breakdown(today: Path, compact: Path) -> None:
    t = breakdown(today, FIRST_RELEASE["chunk_size"], FIRST_RELEASE["zstd_level"])
    c = breakdown(compact, CHUNK_BYTES, ZSTD_LEVEL)
    print("\nwhere the bytes go: each channel written alone, as in its file")
    print("| channel | today msgs | today | compact msgs | compact |")
    print("|---|---|---|---|---|")
    for g in sorted(set(t) | set(c), key=lambda g: -max(t.get(g, (0, 0))[1], c.get(g, (0, 0))[1])):
        (nt, bt), (nc, bc) = t.get(g, (0, 0)), c.get(g, (0, 0))
        print(f"| {g} | {nt} | {_kb(bt)} | {nc} | {_kb(bc)} |")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="cp-bench grids",
        description=__doc__.split("\n\n")[2],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--mcap",
        type=Path,
        default=None,
        help="use this log (cp-fusion --grid-encoding float32) instead of running a demo",
    )
    p.add_argument("--duration", type=float, default=20.0, help="demo length, simulated seconds")
    p.add_argument("--grid-size", type=int, default=1000, help="demo grid cells per side")
    p.add_argument("--resolution", type=float, default=0.2, help="demo cell size, metres")
    p.add_argument("--keep", type=Path, default=None, help="keep the two recordings in this folder")
    p.add_argument("--breakdown", action="store_true", help="also print what each channel costs in each file")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="cp-bench-grids-") as tmp:
        work = a.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        src = a.mcap or run_demo(work / "demo", a.duration, a.grid_size, a.resolution)
        today, compact, today_now = work / "today.mcap", work / "compact.mcap", work / "today-now.mcap"
        sizes = transcode(src, today, compact, today_now)
        if not sizes.get("FusedGrid"):
            raise ConfigurationError(f"{src} holds no fused grid")
        report(sizes, today, compact, today_now)
        if a.breakdown:
            report_breakdown(today, compact)
            writer_cpu(compact, work / "cpu.mcap")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
