"""Bus -> MCAP: subscribe (through ``cp_schemas.bus``) and write every sample.

The Zenoh callback only enqueues (key, payload, receive time); this loop, on the
caller's thread, decodes and writes, and flushes the file at least every
``flush_interval_s`` even when the bus is idle.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

from cp_schemas.bus import Bus, Received
from cp_schemas.signing import Verifier

from .writer import LogWriter, RecordingError

log = logging.getLogger("cp-record")


TURN_ITEMS = 5000
"""Messages written per turn at most: stop and --duration are checked between turns."""


@dataclass
class RecordResult:
    received: int = 0
    overflow: int = 0
    drops: dict[str, int] = field(default_factory=dict)  # by cause (see cp_schemas.queues)
    elapsed_s: float = 0.0


def record_loop(
    bus: Bus,
    writer: LogWriter,
    keyexprs: list[str],
    *,
    stop: threading.Event,
    duration_s: float = 0.0,
    status_every_s: float = 10.0,
    queue_size: int = 50_000,
    queue_bytes: int = 256 * 2**20,
    on_ready=None,
    verifier: Verifier | None = None,
) -> RecordResult:
    """Record until ``stop`` is set or ``duration_s`` has passed. Raises RecordingError.
    The receive queue holds at most ``queue_size`` messages and ``queue_bytes`` bytes (one
    message larger than that is dropped as ``too_large``); every drop is counted by cause.
    Each message is stored with its source and signature; with ``verifier``, with the verdict."""

    def write(r: Received) -> None:
        status = verifier.check(r.key, r.payload, r.attachment).label if verifier is not None else ""
        writer.record(r.key, r.payload, r.recv_ns, r.attachment, r.source, status)

    def write_in_arrival_order(batch: list[Received]) -> None:
        # The receive queue serves keys in turns, which reorders keys when the recorder is behind;
        # the log keeps the order of arrival (stamped on the bus's thread). A turn takes what is
        # queued up to TURN_ITEMS, so turns overlap in time only when it is that far behind.
        for r in sorted(batch, key=lambda r: r.recv_ns):
            write(r)
        res.received += len(batch)

    # one inbox for every key expression: one queue to bound, turns ordered across expressions
    inbox = bus.subscribe(keyexprs, maxsize=queue_size, max_bytes=queue_bytes, decode=False)
    res = RecordResult()
    t0 = time.monotonic()
    last_status = t0
    warned_overflow, warned_at = 0, 0.0
    if on_ready:
        on_ready()
    try:
        while not stop.is_set():
            now = time.monotonic()
            if duration_s and now - t0 >= duration_s:
                break
            first = inbox.get(timeout=0.05)  # block briefly only when nothing is pending
            if first is not None:
                write_in_arrival_order([first, *inbox.drain(max_items=TURN_ITEMS - 1)])
            writer.tick()
            if inbox.overflow > warned_overflow and now - warned_at >= 1.0:
                log.warning("recorder falling behind: %d messages dropped so far (receive queue full)", inbox.overflow)
                warned_overflow, warned_at = inbox.overflow, now
            if status_every_s and now - last_status >= status_every_s:
                last_status = now
                log.info(
                    "recorded %d messages (%d rejected, %d dropped by full queue) into %s",
                    writer.stats.raw + writer.stats.rejected,
                    writer.stats.rejected,
                    inbox.overflow,
                    writer.current_path,
                )
        write_in_arrival_order(inbox.drain())  # what already arrived, before closing
    finally:
        res.overflow = inbox.overflow
        res.drops = dict(inbox.drops())
        res.elapsed_s = time.monotonic() - t0
        inbox.close()
    return res


__all__ = ["record_loop", "RecordResult", "RecordingError"]
