"""``cp-bench grids``: grid bytes on the wire and recording size, today's layout vs compact.

    cp-bench grids [--duration 20] [--grid-size 1000] [--resolution 0.2] [--mcap RUN.mcap]

One demo run (``cp-demo``: SUMO roundabout, 6 agents, ``--grid-encoding float32`` so the log
holds the exact float32 fusion output), or a given log of such a run, is written twice with
the recorder's writer (``LogWriter``, zstd chunks):

* **today**: every grid as the first release put it on the wire -- foxglove.Grid with
  float32 occupancy, uint8 uncertainty and truth masks, uncompressed base64, no ``encoding``
  -- and stored as the first release stored it: the raw message, plus a JSON foxglove.Grid
  copy on the visual channel;
* **compact**: the same grids as ``cp-fusion`` and ``cp-sim`` now send them by default --
  occupancy ``probability_u8`` + zstd, masks zstd (``cp_schemas.grids``) -- stored once
  (``grid_store``: cells in a protobuf foxglove.Grid, the rest on the raw channel).

Both are exact functions of the same float32 grids, so they describe the same run. Printed:
bytes per message on the wire (mean, max) per grid kind and their ratio, and both file sizes
and their ratio. The other messages (CPMs, ground truth, reports) are written unchanged.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

from cp_schemas import codec, grids, models
from cp_schemas.errors import ConfigurationError, Unavailable

from . import reader, registry, visuals
from .writer import LogWriter

GRID_MODELS = (models.FusedGrid, models.UncertaintyMap, models.TruthGrid)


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


def write_as_first_release(w: LogWriter, key: str, payload: bytes, log_time: int) -> None:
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


def transcode(src: Path, today: Path, compact: Path) -> dict[str, dict[str, list[int]]]:
    """Write ``src``'s raw messages into ``today`` and ``compact``; per grid kind, the payload
    sizes of each: {kind: {"today": [...], "compact": [...]}}."""
    sizes: dict[str, dict[str, list[int]]] = defaultdict(lambda: {"today": [], "compact": []})
    flushed_at = 0
    with LogWriter(today) as w_today, LogWriter(compact) as w_compact:
        for lm in reader.iter_messages(src):
            if lm.kind != registry.KIND_RAW:
                continue
            if lm.message.log_time - flushed_at >= w_today.flush_interval_s * 1e9:
                # chunks close as in a live recording: at least every flush interval of log time
                flushed_at = lm.message.log_time
                w_today.flush()
                w_compact.flush()
            payload = bytes(lm.message.data)
            model = registry.model_for_key(lm.topic)
            if model not in GRID_MODELS:
                w_today.record(lm.topic, payload, lm.message.log_time)
                w_compact.record(lm.topic, payload, lm.message.log_time)
                continue
            msg = codec.decode(model, payload)
            quantization: grids.Quantization = "none"
            if isinstance(msg, models.FusedGrid):
                if msg.grid.encoding.quantization != "none" or msg.grid.fields[0].type != models.NumericType.FLOAT32:
                    raise ConfigurationError(
                        f"{src} holds quantised fused grids; record the run with "
                        "cp-fusion --grid-encoding float32 so both layouts are exact"
                    )
                quantization = "probability_u8"
            old = _regrid(msg, "none", "none", legacy=True)
            new = _regrid(msg, quantization, "zstd", legacy=False)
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


def report(sizes: dict[str, dict[str, list[int]]], today: Path, compact: Path) -> None:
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
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="cp-bench-grids-") as tmp:
        work = a.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        src = a.mcap or run_demo(work / "demo", a.duration, a.grid_size, a.resolution)
        today, compact = work / "today.mcap", work / "compact.mcap"
        sizes = transcode(src, today, compact)
        if not sizes.get("FusedGrid"):
            raise ConfigurationError(f"{src} holds no fused grid")
        report(sizes, today, compact)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
