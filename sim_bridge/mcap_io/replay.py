"""MCAP -> bus: publish a log's raw channels with their original keys and timing.

Timing: message i is due at ``start + (log_time_i - log_time_0) / speed`` on
``time.monotonic()`` -- absolute deadlines, so per-message jitter never accumulates into
drift. We sleep to within 1 ms of the deadline and spin the rest. Lateness
(actual - deadline) is measured for every message and reported (p50/p99/max).

Only raw channels (``cp.kind = raw``) are published; the visual ``viz/`` channels and
``cp/_rejected`` never are. Each payload is validated with the contract's codec before it
is sent; a malformed one is skipped with a warning and the replay goes on. Payloads are
published byte for byte as recorded, each with the attachment (signature) its ``cp/_attribution``
record holds, so a replayed grid verifies as the live one did and a consumer that requires
signatures takes a replay too.
"""

from __future__ import annotations

import base64
import binascii
import logging
import multiprocessing as mp
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
import zenoh

from cp_schemas import codec

from . import attribution, reader, registry

log = logging.getLogger("cp-replay")

Publish = Callable[[str, bytes, "bytes | None"], object]
"""``publish(key, payload, attachment)``: the attachment is the recorded signature, or None."""


@dataclass
class ReplayItem:
    key: str
    payload: bytes
    log_time: int
    publish_time: int
    model: type | None
    attachment: bytes | None = None


def _attach(item: ReplayItem, data: bytes) -> None:
    """Give ``item`` the attachment of the attribution record ``data`` written right after it; an
    unreadable record is skipped with a warning (the message goes out unsigned, as a verifier shows)."""
    try:
        rec = attribution.Attribution.model_validate_json(data)
        if rec.key == item.key and rec.log_time_ns == item.log_time and rec.attachment_b64:
            item.attachment = base64.b64decode(rec.attachment_b64, validate=True)
    except (ValueError, binascii.Error) as err:
        log.warning("unreadable %s record skipped (%s)", attribution.TOPIC, str(err).splitlines()[0])


@dataclass
class ReplayStats:
    published: int = 0
    skipped_malformed: int = 0
    filtered: int = 0
    loops: int = 0
    lateness_ns: list[int] = field(default_factory=list)
    wall_s: float = 0.0
    log_span_s: float = 0.0
    truncated: str = ""

    def lateness_ms(self) -> dict[str, float]:
        if not self.lateness_ns:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0, "mean": 0.0}
        a = np.asarray(self.lateness_ns, dtype=np.float64) / 1e6
        return {
            "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)),
            "max": float(a.max()),
            "mean": float(a.mean()),
        }


def _matches(patterns: list[zenoh.KeyExpr], key: str, cache: dict[str, bool]) -> bool:
    hit = cache.get(key)
    if hit is None:
        try:
            ke = zenoh.KeyExpr(key)
            hit = any(p.intersects(ke) for p in patterns)
        except zenoh.ZError:
            hit = False
        cache[key] = hit
    return hit


def iter_replay_items(
    path: str,
    *,
    keys: list[str] | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    stats: ReplayStats | None = None,
) -> Iterator[ReplayItem]:
    """Raw messages of a log in file order, filtered by key expressions and by time
    (seconds from the log's first message), each with its recorded attachment. A message is
    yielded once the next one is read: its attribution record, if any, comes right after it."""
    stats = stats if stats is not None else ReplayStats()
    patterns = [zenoh.KeyExpr(k) for k in (keys or ["**"])]
    cache: dict[str, bool] = {}
    t_first: int | None = None
    res = reader.StreamResult()
    pending: ReplayItem | None = None
    for lm in reader.iter_messages(path, res):
        m = lm.message
        if t_first is None:
            t_first = m.log_time
        if lm.kind == attribution.KIND:
            if pending is not None:
                _attach(pending, bytes(m.data))
            continue
        if pending is not None:
            yield pending
            pending = None
        if lm.kind != registry.KIND_RAW:
            continue
        rel = (m.log_time - t_first) / 1e9
        if (start_s is not None and rel < start_s) or (end_s is not None and rel > end_s):
            stats.filtered += 1
            continue
        if not _matches(patterns, lm.topic, cache):
            stats.filtered += 1
            continue
        model = registry.model_for_schema_name(lm.schema.name) if lm.schema else None
        if model is None:
            model = registry.model_for_key(lm.topic)
        pending = ReplayItem(lm.topic, bytes(m.data), m.log_time, m.publish_time, model)
    if pending is not None:
        yield pending
    if not res.complete and res.error:
        stats.truncated = res.error
        log.warning("log %s ends early (%s): replayed what was readable", path, res.error)


READ_AHEAD = 5000
SPIN_S = 0.0002
"""Sleep until this close to a deadline, then spin: Linux sleeps overshoot by ~60 us."""


def _sleep_until(deadline: float, stop) -> bool:
    """Sleep to ``deadline`` (time.monotonic), spinning the last SPIN_S for precision.
    False if ``stop`` was set meanwhile."""
    remaining = deadline - time.monotonic()
    if remaining > SPIN_S and _wait(stop, remaining - SPIN_S):
        return False
    while time.monotonic() < deadline:
        pass
    return True


def _wait(stop: threading.Event, seconds: float) -> bool:
    """Sleep ``seconds``; True if ``stop`` was set. Short waits use time.sleep (Event.wait
    has coarser wake-ups); long ones wake on ``stop``."""
    if seconds < 0.05:
        time.sleep(seconds)
        return stop.is_set()
    return stop.wait(seconds)


_END = object()


def _read_ahead(it: Iterator[ReplayItem], q: queue.Queue, stop: threading.Event) -> None:
    try:
        for item in it:
            while not stop.is_set():
                try:
                    q.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if stop.is_set():
                return
        q.put(_END)
    except BaseException as err:
        q.put(err)


def _valid_items(
    items: Iterator[ReplayItem], validate: bool, stats: ReplayStats, warn: Callable[[str], None] | None = None
) -> Iterator[ReplayItem]:
    warn = warn or log.warning
    for item in items:
        if validate and item.model is not None:
            try:
                codec.decode(item.model, item.payload)
            except codec.Rejected as rej:
                stats.skipped_malformed += 1
                warn(f"skipping malformed message on {item.key} (log_time {item.log_time}): {rej}")
                continue
        yield item


def _reader_process(path, keys, start_s, end_s, validate, conn) -> None:
    """Child process: read, decompress, filter and validate; send batches to the parent."""
    stats = ReplayStats()
    try:
        batch: list[tuple] = []
        size = 0
        warn = lambda text: conn.send(("warn", text))  # noqa: E731
        items = iter_replay_items(path, keys=keys, start_s=start_s, end_s=end_s, stats=stats)
        for it in _valid_items(items, validate, stats, warn):
            batch.append((it.key, it.payload, it.log_time, it.attachment))
            size += len(it.payload)
            if len(batch) >= 32 or size >= 256 * 1024:
                conn.send(("items", batch))
                batch, size = [], 0
        conn.send(("items", batch))
        if stats.truncated:
            warn(f"log {path} ends early ({stats.truncated}): replayed what was readable")
        conn.send(("end", (stats.skipped_malformed, stats.filtered, stats.truncated)))
    except (BrokenPipeError, EOFError):
        pass
    except BaseException as err:
        try:
            conn.send(("error", f"{type(err).__name__}: {err}"))
        except OSError:
            pass
    finally:
        conn.close()


def _paced_from_process(path, publish, speed, keys, start_s, end_s, validate, stop, stats, keep_lateness):
    """One paced pass. Reading runs in a child process (no GIL shared with the publishing
    thread); this process only receives batches in the slack before each deadline."""
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(
        target=_reader_process, args=(path, keys, start_s, end_s, validate, child), daemon=True, name="cp-replay-reader"
    )
    proc.start()
    child.close()
    buf: deque = deque()
    ended = False
    base_log: int | None = None
    base_mono = 0.0
    last_log = 0

    def receive() -> None:
        nonlocal ended
        try:
            kind, data = parent.recv()
        except EOFError:
            ended = True
            if proc.exitcode not in (None, 0):
                raise RuntimeError(f"replay reader died (exit {proc.exitcode})") from None
            return
        if kind == "items":
            buf.extend(data)
        elif kind == "warn":
            log.warning("%s", data)
        elif kind == "end":
            stats.skipped_malformed += data[0]
            stats.filtered += data[1]
            stats.truncated = data[2]
            ended = True
        elif kind == "error":
            raise RuntimeError(f"replay reader failed: {data}")

    try:
        while not stop.is_set():
            if not buf:
                if ended:
                    break
                receive()
                continue
            key, payload, log_time, attachment = buf[0]
            if base_log is None:
                base_log = log_time
                base_mono = time.monotonic()
            deadline = base_mono + (log_time - base_log) / 1e9 / speed
            while not ended and len(buf) < READ_AHEAD and deadline - time.monotonic() > 0.0008 and parent.poll(0):
                receive()
            if not _sleep_until(deadline, stop):
                break
            late = time.monotonic() - deadline
            publish(key, payload, attachment)
            buf.popleft()
            if keep_lateness:
                stats.lateness_ns.append(int(late * 1e9))
            stats.published += 1
            last_log = max(last_log, log_time)
    finally:
        parent.close()
        proc.join(2)
        if proc.is_alive():
            proc.terminate()
            proc.join(2)
    return base_log, last_log


def replay(
    path: str,
    publish: Publish,
    *,
    speed: float = 1.0,
    as_fast_as_possible: bool = False,
    loop: bool = False,
    loops: int = 1,
    keys: list[str] | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    validate: bool = True,
    stop: threading.Event | None = None,
    keep_lateness: bool = True,
    reader: str = "process",
) -> ReplayStats:
    """Publish the log through ``publish(key, payload, attachment)``; returns timing statistics."""
    if speed <= 0:
        raise ValueError("speed must be > 0")
    stop = stop or threading.Event()
    stats = ReplayStats()
    t_wall0 = time.monotonic()
    n_loop = 0
    while not stop.is_set() and (loop or n_loop < loops):
        n_loop += 1
        if reader == "process" and not as_fast_as_possible:
            first, last = _paced_from_process(
                path, publish, speed, keys, start_s, end_s, validate, stop, stats, keep_lateness
            )
        else:
            it = _valid_items(
                iter_replay_items(path, keys=keys, start_s=start_s, end_s=end_s, stats=stats), validate, stats
            )
            if as_fast_as_possible:
                first, last = _publish_unpaced(it, publish, stop, stats)
            else:
                first, last = _paced_by_thread(it, publish, speed, stop, stats, keep_lateness)
        stats.loops = n_loop
        if first is None:
            break  # nothing to replay: do not spin on --loop
        stats.log_span_s = (last - first) / 1e9
    stats.wall_s = time.monotonic() - t_wall0
    return stats


def _publish_unpaced(
    it: Iterator[ReplayItem], publish: Publish, stop: threading.Event, stats: ReplayStats
) -> tuple[int | None, int]:
    """Everything as fast as the bus takes it; returns the first and last log times."""
    first: int | None = None
    last = 0
    for item in it:
        if stop.is_set():
            break
        publish(item.key, item.payload, item.attachment)
        stats.published += 1
        first = item.log_time if first is None else first
        last = item.log_time
    return first, last


def _paced_by_thread(
    it: Iterator[ReplayItem],
    publish: Publish,
    speed: float,
    stop: threading.Event,
    stats: ReplayStats,
    keep_lateness: bool,
) -> tuple[int | None, int]:
    """Original timing, with a reader thread in this process.

    The reader thread reads, decompresses and validates ahead into a bounded queue; this thread
    only waits for deadlines and publishes. A short GIL switch interval keeps the reader from
    delaying a due message by more than ~0.5 ms.
    """
    q: queue.Queue = queue.Queue(maxsize=READ_AHEAD)
    reader_stop = threading.Event()
    th = threading.Thread(target=_read_ahead, args=(it, q, reader_stop), daemon=True, name="replay-reader")
    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(min(old_switch, 0.0005))
    th.start()
    base_log: int | None = None
    base_mono = 0.0
    last_log = 0
    try:
        while not stop.is_set():
            item = q.get()
            if item is _END:
                break
            if isinstance(item, BaseException):
                raise item
            if base_log is None:
                base_log = item.log_time
                base_mono = time.monotonic()
            deadline = base_mono + (item.log_time - base_log) / 1e9 / speed
            if not _sleep_until(deadline, stop):
                break
            late = time.monotonic() - deadline
            publish(item.key, item.payload, item.attachment)
            if keep_lateness:
                stats.lateness_ns.append(int(late * 1e9))
            stats.published += 1
            last_log = max(last_log, item.log_time)
    finally:
        reader_stop.set()
        while th.is_alive():
            try:
                q.get_nowait()
            except queue.Empty:
                th.join(0.05)
        sys.setswitchinterval(old_switch)
    return base_log, last_log
