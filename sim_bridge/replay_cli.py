"""cp-replay: publish an MCAP log's raw channels onto the bus with original keys and timing.

cp-replay run.mcap [--speed 2.0 | --as-fast-as-possible] [--loop] [--keys ...] [--start S --end S]
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

from cp_schemas import cli
from cp_schemas.bus import Bus, bus_config_from_args
from cp_schemas.errors import StorageError
from sim_bridge.mcap_io.replay import Publish, ReplayStats, replay


def build_parser() -> argparse.ArgumentParser:
    p = cli.parser(
        "cp-replay",
        "Replay a recorded MCAP log onto the bus: the raw channels (not the viz/ ones), with the "
        "original keys, payloads and timing (absolute monotonic deadlines). Malformed messages "
        "are skipped with a warning.",
    )
    p.add_argument("log", help="MCAP file recorded by cp-record")
    sp = p.add_mutually_exclusive_group()
    sp.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    sp.add_argument("--as-fast-as-possible", action="store_true", help="no pacing at all")
    p.add_argument("--loop", action="store_true", help="replay again and again until Ctrl-C")
    p.add_argument(
        "--keys",
        action="append",
        default=None,
        metavar="KEYEXPR",
        help="only keys matching this key expression (repeatable; default all)",
    )
    p.add_argument("--start", type=float, default=None, help="start S seconds into the log")
    p.add_argument("--end", type=float, default=None, help="stop S seconds into the log")
    p.add_argument(
        "--startup-delay",
        type=float,
        default=1.0,
        help="seconds to wait after joining the bus before the first message (discovery)",
    )
    p.add_argument(
        "--linger", type=float, default=0.5, help="seconds to keep the session open after the last message (delivery)"
    )
    p.add_argument(
        "--drop-when-congested",
        action="store_true",
        help="publish small messages express (sent at once), like live senders (default: every message "
        "batched); congestion control is Block either way, so the replay delivers every message",
    )
    p.add_argument("--no-validate", action="store_true", help="do not validate payloads before sending")
    return p


def _publisher(bus: Bus, drop_when_congested: bool) -> Publish:
    """Small messages express, like live senders, or every message batched (``large``); each
    with the signature it was recorded with. Congestion control is Block either way
    (``Bus.publisher``): a replay loses nothing."""
    large = None if drop_when_congested else True

    def publish(key: str, payload: bytes, attachment: bytes | None) -> None:
        bus.publish(key, payload, large=large, attachment=attachment)

    return publish


def _replay_onto_bus(args: argparse.Namespace, log: logging.Logger, stop: threading.Event) -> ReplayStats | None:
    """Join the bus, wait for discovery, replay the log and linger for delivery; None when
    stopped before the first message."""
    with Bus(bus_config_from_args(args)) as bus:
        bus.declare_alive(args.scenario, "replay", str(bus.session.zid())[:16])
        if stop.wait(args.startup_delay):
            return None
        publish = _publisher(bus, args.drop_when_congested)
        log.info("replaying %s (speed %s)", args.log, "max" if args.as_fast_as_possible else args.speed)
        stats = replay(
            args.log,
            publish,
            speed=args.speed,
            as_fast_as_possible=args.as_fast_as_possible,
            loop=args.loop,
            keys=args.keys,
            start_s=args.start,
            end_s=args.end,
            validate=not args.no_validate,
            stop=stop,
        )
        time.sleep(args.linger)
    return stats


def _report(stats: ReplayStats, path: str, log: logging.Logger) -> int:
    """Log the replay's figures; exit code 3 when the log was damaged (even if part of it went out)."""
    lat = stats.lateness_ms()
    log.info(
        "published %d messages (%d malformed skipped, %d filtered) in %.2f s, %d loop(s); "
        "lateness p50 %.3f ms, p99 %.3f ms, max %.3f ms",
        stats.published,
        stats.skipped_malformed,
        stats.filtered,
        stats.wall_s,
        stats.loops,
        lat["p50"],
        lat["p99"],
        lat["max"],
    )
    if stats.truncated and stats.published == 0:
        log.error("nothing replayable in %s: %s", path, stats.truncated)
        return 3
    if stats.truncated:  # what was readable went out, but the log is damaged: say so in the exit code
        log.error(
            "log %s is damaged (%s): replayed the %d messages before the damage; salvage the rest "
            "with cp-record --recover %s -o FIXED.mcap",
            path,
            stats.truncated,
            stats.published,
            path,
        )
        return 3
    return 0


@cli.entry_point("cp-replay")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = cli.setup_logging(args.log_level, "cp-replay")
    if args.speed <= 0:
        cli.fail(log, "--speed must be > 0")
    stop = cli.stop_event()
    try:
        open(args.log, "rb").close()
    except OSError as err:
        raise StorageError(f"cannot read {args.log}: {err.strerror or err}") from err
    stats = _replay_onto_bus(args, log, stop)
    if stats is None:
        return 0
    return _report(stats, args.log, log)


if __name__ == "__main__":
    raise SystemExit(main())
