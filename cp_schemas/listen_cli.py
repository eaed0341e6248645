"""cp-listen: print live bus traffic (key, sender, seq, age, size, rate) and rejections."""

from __future__ import annotations

import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field

from . import cli, models
from .bus import Bus, Inbox, RateMeter, bus_config_from_args
from .meta import meta_of


@dataclass
class KeyStats:
    count: int = 0
    rejected: int = 0
    bytes: int = 0
    last_seq: int | None = None
    last_age_ms: float = float("nan")
    sender: str = ""
    rate: RateMeter = field(default_factory=RateMeter)


@cli.entry_point("cp-listen")
def main(argv: list[str] | None = None) -> int:
    p = cli.parser(
        "cp-listen",
        "Print live traffic on the cp bus: one line per message, or a per-key table with --table.",
        scenario=False,
    )
    p.add_argument("keyexpr", nargs="?", default="cp/**", help="Zenoh key expression to listen to")
    p.add_argument(
        "--table",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="instead of one line per message, print a per-key table every SECONDS",
    )
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: run until Ctrl-C)")
    args = p.parse_args(argv)
    log = cli.setup_logging(args.log_level, "cp-listen")
    stop = cli.stop_event()
    stats: dict[str, KeyStats] = defaultdict(KeyStats)
    out = sys.stdout
    with Bus(bus_config_from_args(args)) as bus:
        inbox = bus.subscribe(args.keyexpr, maxsize=100000)
        if args.table <= 0:
            print(f"{'key':<34} {'sender':>14} {'seq':>8} {'age_ms':>9} {'bytes':>8} {'rate_hz':>8}", file=out)
        t0 = last_table = time.monotonic()
        while not stop.is_set():
            if args.duration and time.monotonic() - t0 >= args.duration:
                break
            r = inbox.get(timeout=0.2)
            now = time.monotonic()
            if r is not None:
                s = stats[r.key]
                if len(stats) > MAX_KEYS:  # invented keys must not grow the table without bound
                    stats.pop(next(iter(stats)))
                s.count += 1
                s.bytes += r.size
                s.rate.tick(now)
                if r.msg is None:
                    s.rejected += 1
                    if args.table <= 0:
                        print(f"{r.key:<34} REJECTED {r.rejected} ({r.size} B)", file=out, flush=True)
                else:
                    m = meta_of(r.msg)
                    s.sender, s.last_seq = m.sender, m.seq
                    s.last_age_ms = (r.recv_ns - m.generation_ns) / 1e6
                    if args.table <= 0:
                        seq = "-" if m.seq is None else str(m.seq)
                        print(
                            f"{r.key:<34} {m.sender:>14} {seq:>8} {s.last_age_ms:>9.1f} {r.size:>8} "
                            f"{s.rate.rate(now):>8.1f}{_inputs(r.msg)}",
                            file=out,
                            flush=True,
                        )
            if args.table > 0 and now - last_table >= args.table:
                last_table = now
                print(
                    f"\n{'key':<34} {'sender':>14} {'count':>7} {'rej':>5} {'seq':>8} {'age_ms':>9} "
                    f"{'kB':>9} {'rate_hz':>8}",
                    file=out,
                )
                for key in sorted(stats):
                    s = stats[key]
                    print(
                        f"{key:<34} {s.sender:>14} {s.count:>7} {s.rejected:>5} {str(s.last_seq):>8} "
                        f"{s.last_age_ms:>9.1f} {s.bytes / 1e3:>9.1f} {s.rate.rate(now):>8.1f}",
                        file=out,
                    )
                if inbox.overflow:
                    print(f"dropped before decoding: {_drops(inbox)}", file=out)
                out.flush()
        if inbox.overflow:
            log.warning("dropped %d samples (%s): the terminal could not keep up", inbox.overflow, _drops(inbox))
    return 0


MAX_KEYS = 4096


def _inputs(msg: object) -> str:
    """A fusion report's input counts (what it fused, superseded, left stale, refused)."""
    if not isinstance(msg, models.ReliabilityReport):
        return ""
    h = msg.inputs
    return (
        f"  accepted={h.accepted} superseded={h.superseded} stale={h.stale} "
        f"rejected={sum(h.rejected.values())} dropped={sum(h.dropped.values())}"
    )


def _drops(inbox: Inbox) -> str:
    """Drops by cause, and the keys that lost most (who floods)."""
    causes = ", ".join(f"{k} {v}" for k, v in sorted(inbox.drops().items()))
    worst = ", ".join(f"{k} {v}" for k, v in inbox.worst_senders(3))
    return f"{causes}; most from {worst}"


if __name__ == "__main__":
    raise SystemExit(main())
