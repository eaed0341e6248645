"""cp-listen: print live bus traffic (key, sender, seq, age, size, rate) and rejections.

Every sample on the listened keys is shown, whatever it holds: a message of ours with its
sender, sequence number and age; a payload that fails validation as REJECTED with the reason
naming the field; a key that carries no message model of ours (or a model without a stamp) by
its key and size. Nothing a sender puts on the bus stops the listener. Each line also names the
session the sample came from (``src=``, the ZenohId its source info claims) and its signature's
status (``sig=``: verified, unsigned or bad_signature:<why>, against ``--trust-key``), and marks
``DUPLICATE_SOURCE`` while a key is heard from two sessions.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import TextIO

from . import cli, models, signing
from .bus import Bus, Inbox, RateMeter, Received, bus_config_from_args
from .meta import meta_of
from .sources import SourceTracker

MAX_KEYS = 4096
NO_MODEL = "(no model)"


@dataclass
class KeyStats:
    count: int = 0
    rejected: int = 0
    bytes: int = 0
    last_seq: int | None = None
    last_age_ms: float = float("nan")
    sender: str = ""
    rate: RateMeter = field(default_factory=RateMeter)
    source: str = ""
    signature: str = ""
    duplicate_source: int = 0  # samples heard while another session also published on this key


def build_parser() -> argparse.ArgumentParser:
    p = cli.parser(
        "cp-listen",
        "Print live traffic on the cp bus: one line per message, or a per-key table with --table.",
        scenario=False,
    )
    p.add_argument(
        "keyexpr",
        nargs="?",
        default=None,
        help="Zenoh key expression to listen to (default: cp/<scenario>/** with --scenario, else cp/**); "
        "a pattern given here wins over --scenario",
    )
    p.add_argument(
        "--scenario",
        default=None,
        help="listen to this scenario's key space cp/<scenario>/** (when no key expression is given)",
    )
    p.add_argument(
        "--table",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="instead of one line per message, print a per-key table every SECONDS",
    )
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: run until Ctrl-C)")
    signing.add_trust_key_argument(
        p,
        "Ed25519 public key (or a folder of them) whose signatures count as verified (repeatable); "
        "each message shows sig=verified, unsigned or bad_signature (a signature by any other key)",
    )
    return p


def keyexpr_of(args: argparse.Namespace) -> str:
    """The key expression to listen to: the one given, else the scenario's key space, else cp/**."""
    if args.keyexpr:
        return str(args.keyexpr)
    return f"cp/{args.scenario}/**" if args.scenario else "cp/**"


@cli.entry_point("cp-listen")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = cli.setup_logging(args.log_level, "cp-listen")
    keyexpr = keyexpr_of(args)
    verifier = signing.Verifier.from_files(args.trust_key)
    if not args.trust_key:
        log.warning("no --trust-key: a signed message shows sig=bad_signature:unknown_key")
    stop = cli.stop_event()
    with Bus(bus_config_from_args(args)) as bus:
        inbox = bus.subscribe(keyexpr, maxsize=100000, verifier=verifier)
        log.info("listening on %s", keyexpr)
        listener = Listener(sys.stdout, table=args.table > 0, log=log)
        t0 = last_table = time.monotonic()
        while not stop.is_set():
            if args.duration and time.monotonic() - t0 >= args.duration:
                break
            r = inbox.get(timeout=0.2)
            now = time.monotonic()
            if r is not None:
                listener.take(r, now)
            if args.table > 0 and now - last_table >= args.table:
                last_table = now
                listener.table(now, inbox)
        if inbox.overflow:
            log.warning("dropped %d samples (%s): the terminal could not keep up", inbox.overflow, _drops(inbox))
    return 0


class Listener:
    """What cp-listen shows: one line per sample, or the per-key statistics for a table."""

    def __init__(self, out: TextIO, *, table: bool, log: logging.Logger) -> None:
        self.out, self.lines, self.log = out, not table, log
        self.stats: dict[str, KeyStats] = defaultdict(KeyStats)
        self.sources = SourceTracker()
        if self.lines:
            print(f"{'key':<34} {'sender':>14} {'seq':>8} {'age_ms':>9} {'bytes':>8} {'rate_hz':>8}", file=out)

    def take(self, r: Received, now: float) -> None:
        """Count and show one sample; never raises on what the sample holds."""
        s = self.stats[r.key]
        if len(self.stats) > MAX_KEYS:  # invented keys must not grow the table without bound
            self.sources.forget(next(iter(self.stats)))
            self.stats.pop(next(iter(self.stats)))
        s.count += 1
        s.bytes += r.size
        s.rate.tick(now)
        s.source, s.signature = r.source[:8] or "-", r.signature
        dup = self.sources.heard(r.key, r.source, now)
        s.duplicate_source += dup
        attr = f"  src={s.source} sig={s.signature}" + ("  DUPLICATE_SOURCE" if dup else "")
        if r.msg is None and r.rejected is not None and r.rejected.reason != "unknown_key":
            s.rejected += 1
            self._print(f"{r.key:<34} REJECTED {r.rejected.label} ({r.size} B): {r.rejected.detail[:100]}{attr}")
            return
        s.sender, s.last_seq, s.last_age_ms, extra = _describe(r)
        seq = "-" if s.last_seq is None else str(s.last_seq)
        age = "-" if math.isnan(s.last_age_ms) else f"{s.last_age_ms:.1f}"
        self._print(f"{r.key:<34} {s.sender:>14} {seq:>8} {age:>9} {r.size:>8} {s.rate.rate(now):>8.1f}{attr}{extra}")

    def _print(self, line: str) -> None:
        if self.lines:
            print(line, file=self.out, flush=True)

    def table(self, now: float, inbox: Inbox) -> None:
        out = self.out
        print(
            f"\n{'key':<34} {'sender':>14} {'count':>7} {'rej':>5} {'seq':>8} {'age_ms':>9} {'kB':>9} {'rate_hz':>8} "
            f"{'src':>8} {'sig':>13} {'dup_src':>7}",
            file=out,
        )
        for key in sorted(self.stats):
            s = self.stats[key]
            print(
                f"{key:<34} {s.sender:>14} {s.count:>7} {s.rejected:>5} {str(s.last_seq):>8} "
                f"{s.last_age_ms:>9.1f} {s.bytes / 1e3:>9.1f} {s.rate.rate(now):>8.1f} "
                f"{s.source:>8} {s.signature:>13} {s.duplicate_source:>7}",
                file=out,
            )
        if inbox.overflow:
            print(f"dropped before decoding: {_drops(inbox)}", file=out)
        out.flush()


def _describe(r: Received) -> tuple[str, int | None, float, str]:
    """(sender, seq, age in ms or NaN, extra text) of a sample; a key without a model of ours,
    or a model without sender and stamp, by its key and size alone."""
    if r.msg is None:
        return NO_MODEL, None, float("nan"), "  (no message model for this key)"
    try:
        m = meta_of(r.msg)
    except Exception:  # a model meta_of does not know: shown by key and size, never a crash
        return type(r.msg).__name__[:14], None, float("nan"), ""
    age = float("nan") if m.generation_ns is None else (r.recv_ns - m.generation_ns) / 1e6
    return m.sender, m.seq, age, _inputs(r.msg)


def _inputs(msg: object) -> str:
    """A fusion report's input counts (what it fused, superseded, left stale, refused)."""
    if not isinstance(msg, models.ReliabilityReport):
        return ""
    h = msg.inputs
    return (
        f"  accepted={h.accepted} superseded={h.superseded} stale={h.stale} "
        f"rejected={sum(h.rejected.values())} dropped={sum(h.dropped.values())} "
        f"duplicate_source={h.duplicate_source}{h.duplicate_source_stations or ''}"
    )


def _drops(inbox: Inbox) -> str:
    """Drops by cause, and the keys that lost most (who floods)."""
    causes = ", ".join(f"{k} {v}" for k, v in sorted(inbox.drops().items()))
    worst = ", ".join(f"{k} {v}" for k, v in inbox.worst_senders(3))
    return f"{causes}; most from {worst}"


if __name__ == "__main__":
    raise SystemExit(main())
