"""cp-record: record the bus into MCAP (raw + Foxglove channels), or salvage a damaged log.

cp-record --out run.mcap [--keys 'cp/**'] [--rotate-mb N | --rotate-s N] [--duration S]
cp-record --recover damaged.mcap -o fixed.mcap
"""

from __future__ import annotations

import argparse
import logging
import sys

from cp_schemas import cli
from cp_schemas.bus import Bus, bus_config_from_args
from cp_schemas.errors import StorageError
from cp_schemas.signing import Verifier, add_trust_key_argument
from sim_bridge.mcap_io import reader
from sim_bridge.mcap_io.live import LiveView, LiveViewUnavailable, parse_address
from sim_bridge.mcap_io.recorder import record_loop
from sim_bridge.mcap_io.writer import CHUNK_BYTES, ZSTD_LEVEL, LogWriter, RecordingError

EXIT_IO = StorageError.exit_code


def build_parser() -> argparse.ArgumentParser:
    p = cli.parser(
        "cp-record",
        "Record every message on the bus into MCAP: one raw channel per key (JSON, schema from "
        "the pydantic model) plus foxglove.Grid / SceneUpdate / FrameTransform channels, so the "
        "log opens in Foxglove or Lichtblick. With --recover, salvage a damaged log instead.",
        scenario=False,
    )
    p.add_argument(
        "--scenario",
        default=None,
        help="record only this scenario's key space cp/<scenario>/** (default: every cp/** key)",
    )
    p.add_argument("--out", "-o", help="output MCAP file (with rotation: NAME_0000.mcap, NAME_0001.mcap, ...)")
    p.add_argument(
        "--keys",
        action="append",
        default=None,
        metavar="KEYEXPR",
        help="key expression to record (repeatable; default cp/**)",
    )
    rot = p.add_mutually_exclusive_group()
    rot.add_argument("--rotate-mb", type=float, default=None, help="start a new file after N MB")
    rot.add_argument("--rotate-s", type=float, default=None, help="start a new file after N seconds")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: until Ctrl-C/SIGTERM)")
    p.add_argument(
        "--flush-s",
        type=float,
        default=0.25,
        help="close the open chunk and flush at least this often: the most a SIGKILL loses",
    )
    p.add_argument(
        "--chunk-kb",
        type=int,
        default=CHUNK_BYTES // 1024,
        help="MCAP chunk size bound in KiB (chunks normally close every --flush-s, before this)",
    )
    p.add_argument(
        "--zstd-level",
        type=int,
        default=ZSTD_LEVEL,
        help="zstd level of the MCAP chunks (1..22; higher: smaller files, more CPU)",
    )
    p.add_argument("--fsync", action="store_true", help="also fsync at every flush (survives power loss)")
    p.add_argument("--no-visuals", action="store_true", help="raw channels only (no foxglove.* channels)")
    p.add_argument("--status-every", type=float, default=10.0, help="seconds between progress lines (0: never)")
    p.add_argument(
        "--queue-items",
        type=int,
        default=50_000,
        help="receive queue: at most this many messages wait for the writer (more: dropped, counted)",
    )
    p.add_argument(
        "--queue-mb",
        type=float,
        default=256.0,
        help="receive queue: at most this many MB wait for the writer (more: dropped, counted)",
    )
    p.add_argument(
        "--foxglove-ws",
        metavar="[HOST:]PORT",
        default=None,
        help="also serve the visual channels live to the Foxglove app over WebSocket "
        "(needs foxglove-sdk), e.g. 8765 or 0.0.0.0:8765",
    )
    p.add_argument("--recover", metavar="DAMAGED", help="salvage DAMAGED.mcap into --out/-o and exit")
    add_trust_key_argument(
        p,
        "Ed25519 public key (or folder of them): store with each signed message whether it "
        "verified live (verified/bad_signature; cp-log verify checks the stored signatures again)",
    )
    return p


def _recover(args: argparse.Namespace, log: logging.Logger) -> int:
    if not args.out:
        cli.fail(log, "--recover needs -o/--out FIXED.mcap")
    try:
        rep = reader.recover(args.recover, args.out)
    except (OSError, ValueError) as err:
        raise StorageError(f"recover failed: {err}") from err
    print(rep.summary(), flush=True)
    return 0 if rep.messages or rep.complete else 1


def _open_writer(args: argparse.Namespace, keyexprs: list[str]) -> LogWriter:
    try:
        return LogWriter(
            args.out,
            rotate_bytes=int(args.rotate_mb * 1e6) if args.rotate_mb else None,
            rotate_s=args.rotate_s,
            chunk_size=args.chunk_kb * 1024,
            flush_interval_s=args.flush_s,
            zstd_level=args.zstd_level,
            visuals=not args.no_visuals,
            fsync=args.fsync,
            metadata={"tool": "cp-record", "keys": ",".join(keyexprs), "argv": " ".join(sys.argv[1:])[:1000]},
        )
    except RecordingError as err:
        raise StorageError(f"cannot record: {err}") from err


def _start_live_view(address: str, writer: LogWriter, log: logging.Logger) -> LiveView:
    """The optional Foxglove WebSocket view, fed by the writer's visual channels."""

    try:
        host, port = parse_address(address)
        live = LiveView(host, port)
    except (LiveViewUnavailable, ValueError, RuntimeError, OSError) as err:
        writer.abort()
        cli.fail(log, f"cannot start the Foxglove live view: {err}")
    writer.visual_sink = live.log
    return live


@cli.entry_point("cp-record")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = cli.setup_logging(args.log_level, "cp-record")
    if args.recover:
        return _recover(args, log)
    if not args.out:
        cli.fail(log, "--out FILE.mcap is required")
    if not 1 <= args.zstd_level <= 22:
        cli.fail(log, f"--zstd-level {args.zstd_level} is not in 1..22")
    keyexprs = args.keys or [f"cp/{args.scenario}/**" if args.scenario else "cp/**"]
    verifier = Verifier.from_files(args.trust_key) if args.trust_key else None
    stop = cli.stop_event()
    writer = _open_writer(args, keyexprs)
    live = _start_live_view(args.foxglove_ws, writer, log) if args.foxglove_ws else None
    try:
        with Bus(bus_config_from_args(args)) as bus:
            # presence like every other process (under the default key space when recording all)
            bus.declare_alive(args.scenario or cli.DEFAULT_SCENARIO, "recorder", str(bus.session.zid())[:16])
            res = record_loop(
                bus,
                writer,
                keyexprs,
                stop=stop,
                duration_s=args.duration,
                status_every_s=args.status_every,
                queue_size=max(1, args.queue_items),
                queue_bytes=max(1, int(args.queue_mb * 2**20)),
                on_ready=lambda: log.info("recording %s into %s", " ".join(keyexprs), writer.current_path),
                verifier=verifier,
            )
        writer.end_metadata["dropped_queue_full"] = str(res.overflow)
        for cause, n in sorted(res.drops.items()):
            writer.end_metadata[f"dropped_{cause}"] = str(n)
        writer.close()
    except RecordingError as err:
        writer.abort()
        log.error("recording stopped: %s", err)
        log.error(
            "data written before the error is in %s (salvage with cp-record --recover)", ", ".join(writer.stats.files)
        )
        return EXIT_IO
    finally:
        if live is not None:
            live.close()
    s = writer.stats
    by_cause = ", ".join(f"{k} {v}" for k, v in sorted(res.drops.items())) or "none"
    log.info(
        "recorded %d raw, %d visual, %d rejected messages (%d dropped before writing: %s) in %.1f s into %s",
        s.raw,
        s.visual,
        s.rejected,
        res.overflow,
        by_cause,
        res.elapsed_s,
        ", ".join(s.files),
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
