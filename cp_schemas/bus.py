"""The typed bus: the one place that opens Zenoh sessions and moves models over them.

Design rules this module enforces for every process:

* Zenoh runs subscriber callbacks on its own threads. Our callbacks only copy the
  payload and the receive time into a bounded queue (``queues.FairQueue``: items and bytes,
  one FIFO per key served in turn); decoding, validation and all real work happen in the
  consumer's thread when it calls ``Inbox.get``. A full queue drops the oldest sample of
  the key holding the most bytes and counts it by cause (``Inbox.drops()``) rather than
  stalling Zenoh.
* Every message carries its own generation stamp (Zenoh timestamps are optional), and
  receivers stamp arrival with ``time.time_ns()`` so age = recv - generation is measurable
  on hosts whose clocks are synchronised (one host: always).
* Attribution (``signing``): with a ``Bus.signer`` every put carries an Ed25519 signature of
  key and payload in its attachment, and every put names its session in Zenoh's source info
  (claimed by the sender, not proven: a de-duplication key, while the signature is the proof).
  Each ``Received`` carries both (``attachment``, ``source``); an inbox with a ``Verifier``
  sets ``signature`` and, with ``require_signed``, refuses what does not verify (counted).
* Presence is Zenoh liveliness: each process declares ``cp/<s>/alive/<role>/<id>``. The
  link lease is lowered (default 1 s) so a killed or cut-off process is noticed in about a
  second instead of Zenoh's default 10 s.
"""

from __future__ import annotations

import json
import os
import queue
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import zenoh

from . import codec, keys, models, signals, signing
from .bus_config import (  # re-exported: the bus flags are part of the bus's interface
    BusConfig,
    Mode,
    add_bus_arguments,
    bus_config_from_args,
    connect_endpoints,
    route_zenoh_logs,
    zenoh_config,
)
from .errors import Interrupted
from .queues import FairQueue

__all__ = [
    "Bus",
    "BusConfig",
    "Inbox",
    "Mode",
    "PresenceWatch",
    "RateMeter",
    "Received",
    "add_bus_arguments",
    "bus_config_from_args",
    "zenoh_config",
]


def _undeclare(sub: zenoh.Subscriber[Any] | None) -> None:
    """Undeclare a subscriber if there is one (a closed session makes that a no-op)."""
    if sub is not None:
        try:
            sub.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub omits "-> None"
        except zenoh.ZError:
            pass


@dataclass(slots=True)
class Received:
    """One sample handed from Zenoh's thread to ours, decoded on our side."""

    key: str
    payload: bytes
    recv_ns: int
    msg: models.Strict | None = None
    rejected: codec.Rejected | None = None
    attachment: bytes | None = None
    source: str = ""  # the sending session's ZenohId as its source info claims ("" if none)
    signature: str = ""  # with a verifier: verified, unsigned or bad_signature

    @property
    def size(self) -> int:
        return len(self.payload)

    @property
    def ok(self) -> bool:
        return self.msg is not None


_Item = tuple[str, bytes, int, bytes | None, str]  # key, payload, receive ns, attachment, source


def _received(item: _Item) -> Received:
    key, payload, recv_ns, attachment, source = item
    return Received(key, payload, recv_ns, attachment=attachment, source=source)


DEFAULT_MAX_BYTES = 256 * 2**20
# ``Inbox.batches``: at most this many of one key's queued samples per turn (3 s of a 10 Hz
# station): a flood on one key is worked through in slices, the other keys served in between
BATCH_PER_TURN = 32
"""Receive-queue byte bound of an inbox (besides its item bound)."""


class Inbox:
    """A bounded, per-key fair queue fed by a Zenoh subscriber callback; decoding happens
    in ``get``. ``max_item_bytes``: larger samples are dropped before they are copied."""

    def __init__(
        self,
        maxsize: int = 10000,
        decode: bool = True,
        max_bytes: int = DEFAULT_MAX_BYTES,
        max_item_bytes: int | None = None,
        verifier: signing.Verifier | None = None,
        require_signed: bool = False,
    ) -> None:
        self._q: FairQueue[_Item] = FairQueue(maxsize, max_bytes, max_item_bytes)
        self._decode = decode
        self.verifier = verifier or (signing.Verifier() if require_signed else None)
        self.require_signed = require_signed
        self.received = 0
        self.rejects = codec.RejectCounter()
        self._sub: zenoh.Subscriber[Any] | None = None
        self._more: list[zenoh.Subscriber[Any]] = []  # further key expressions into the same queue

    def _callback(self, sample: zenoh.Sample) -> None:
        # Runs on a Zenoh thread: copy and enqueue, nothing else (never blocks: the FairQueue
        # drops instead, counted).
        key = str(sample.key_expr)
        n = len(sample.payload)
        if n > self._q.max_item_bytes:
            self._q.refuse(key)  # counted as too_large, nothing copied
            return
        att = sample.attachment
        si = sample.source_info
        src = str(si.source_id.zid) if si is not None else ""
        blob = att.to_bytes() if att is not None else None
        self._q.put(key, (key, sample.payload.to_bytes(), time.time_ns(), blob, src), n)

    def prefer(self, keys: set[str] | frozenset[str]) -> None:
        """Serve samples on these keys first (``FairQueue.prefer``): e.g. the stations a server
        already holds, so a flood on thousands of other keys cannot age their next CPM out."""
        self._q.prefer(keys)

    @property
    def overflow(self) -> int:
        """Samples dropped before decoding (all causes)."""
        return self._q.total_dropped

    def drops(self) -> dict[str, int]:
        """Samples dropped before decoding, by cause (see ``queues``)."""
        return self._q.drops()

    def preferred_drops(self) -> tuple[dict[str, int], dict[str, int]]:
        """Of the drops, those of preferred keys (``prefer``): by cause, and by key (the keys
        preferred now); see ``FairQueue.preferred_drops``."""
        return self._q.preferred_drops()

    def worst_senders(self, n: int = 5) -> list[tuple[str, int]]:
        """The keys that lost most samples to drops."""
        return self._q.dropped_from.most_common(n)

    def get(self, timeout: float | None = None) -> Received | None:
        """Next sample (decoded unless ``decode=False``); None on timeout."""
        item = self._q.get(timeout)
        if item is None:
            return None
        self.received += 1
        r = _received(item)
        if self._decode:
            self.decode(r)
        return r

    def decode(self, r: Received) -> Received:
        """Check the signature (with a verifier), decode and validate ``r`` in place (``msg``,
        or ``rejected``, counted). With ``require_signed`` a message that does not verify is
        rejected as ``unsigned`` or ``bad_signature:<why>`` before it is parsed."""
        if self.verifier is not None:
            v = self.verifier.check(r.key, r.payload, r.attachment)
            r.signature = v.label
            if self.require_signed and v.status != signing.Status.VERIFIED:
                r.rejected = codec.Rejected(v.label, "attachment", f"signer {v.key_id or 'none'}")
                self.rejects.add(r.rejected, r.key)
                return r
        try:
            r.msg = codec.decode_for_key(r.key, r.payload)
        except codec.Rejected as rej:
            r.rejected = rej
            self.rejects.add(rej, r.key)
        return r

    def batches(self, budget_s: float | None = None) -> Iterator[list[Received]]:
        """Each key's queued samples at once (oldest first, not decoded: see ``decode``), one
        key after another, until the queue is empty or ``budget_s`` has passed since the
        first (the time the caller spends between batches counts)."""
        deadline = None if budget_s is None else time.perf_counter() + budget_s
        while (got := self._q.get_sender(max_items=BATCH_PER_TURN)) is not None:
            batch = [_received(item) for item in got[1]]
            self.received += len(batch)
            yield batch
            if deadline is not None and time.perf_counter() > deadline:
                return

    def drain(self, max_items: int = 100000, budget_s: float | None = None) -> list[Received]:
        """What is queued, up to ``max_items`` or until ``budget_s`` of decoding has passed
        (the rest stays queued, bounded: a flood cannot hold the caller here)."""
        out = []
        deadline = None if budget_s is None else time.perf_counter() + budget_s
        for _ in range(max_items):
            r = self.get(timeout=0)
            if r is None:
                break
            out.append(r)
            if deadline is not None and time.perf_counter() > deadline:
                break
        return out

    def qsize(self) -> int:
        return len(self._q)

    def close(self) -> None:
        _undeclare(self._sub)
        self._sub = None
        for sub in self._more:
            _undeclare(sub)
        self._more = []


@dataclass(frozen=True, slots=True)
class PresenceEvent:
    key: str
    role: str
    ident: str
    alive: bool
    t_ns: int


class PresenceWatch:
    """Joins and leaves of processes, from liveliness tokens (with history: tokens that
    were already alive when we started are reported as joins first)."""

    def __init__(self) -> None:
        self._q: queue.Queue[PresenceEvent] = queue.Queue()
        self.alive: dict[str, PresenceEvent] = {}
        self._lock = threading.Lock()
        self._sub: zenoh.Subscriber[Any] | None = None

    def _callback(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            p = keys.parse(key)
            role, ident = p.role or "", p.ident or ""
        except keys.KeyError_:
            role, ident = "", key
        ev = PresenceEvent(key, role, ident, sample.kind == zenoh.SampleKind.PUT, time.time_ns())
        with self._lock:
            if ev.alive:
                self.alive[key] = ev
            else:
                self.alive.pop(key, None)
        self._q.put(ev)

    def get(self, timeout: float | None = None) -> PresenceEvent | None:
        try:
            return self._q.get(timeout=timeout)
        except queue.Empty:
            return None

    def alive_idents(self, role: str | None = None) -> set[str]:
        with self._lock:
            return {e.ident for e in self.alive.values() if role is None or e.role == role}

    def close(self) -> None:
        _undeclare(self._sub)
        self._sub = None


class Bus:
    """A Zenoh session speaking our models. Use as a context manager. ``signer``: set it to
    sign every message this bus publishes (``signing.signer_for``)."""

    signer: signing.Signer | None = None
    _sn = 0  # source-info sequence number of this bus's puts

    def __init__(self, cfg: BusConfig | None = None, access_control: dict[str, Any] | None = None) -> None:
        self.cfg = cfg or BusConfig()
        zc = zenoh_config(self.cfg)
        self.connect_endpoints = connect_endpoints(zc)
        if access_control is not None:  # a router's access-control rules (cp_schemas.secure.acl)
            zc.insert_json5("access_control", json.dumps(access_control))
        route_zenoh_logs()
        self.session = _open(zc, self.cfg, self.connect_endpoints)
        self._publishers: dict[tuple[str, bool], zenoh.Publisher] = {}
        self._closeables: list[Inbox | PresenceWatch | zenoh.LivelinessToken] = []
        self._lock = threading.Lock()

    # -- publishing ----------------------------------------------------------------
    def publisher(self, key: str, *, large: bool = False) -> zenoh.Publisher:
        """A declared publisher for ``key``.

        Congestion control is Block for every message: Zenoh's Drop gives up after about
        1 ms of a full queue, which on a loaded host silently loses CPMs and grids (seen in
        our tests). Loss is modelled explicitly by the agent's link model instead. Small
        messages are express (sent at once, no batching delay); large ones (grids) batch.
        """
        k = (key, large)
        with self._lock:
            pub = self._publishers.get(k)
            if pub is None:
                pub = self.session.declare_publisher(
                    key,
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    express=not large,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
                self._publishers[k] = pub
            return pub

    def publish(
        self, key: str, msg: models.Strict | bytes, *, large: bool | None = None, attachment: bytes | None = None
    ) -> int:
        """Encode (if a model) and put, signed with this bus's key if it has one. A given
        ``attachment`` (a recorded signature, as cp-replay sends) goes out as it is instead.
        Returns the payload size in bytes."""
        payload = bytes(msg) if isinstance(msg, (bytes, bytearray)) else codec.encode(msg)
        if large is None:
            large = len(payload) > 64 * 1024
        pub = self.publisher(key, large=large)
        att = attachment
        if att is None and self.signer is not None:
            att = self.signer.attachment(key, payload)
        with self._lock:
            self._sn += 1
            sn = self._sn
        pub.put(payload, attachment=att, source_info=zenoh.SourceInfo(pub.id, sn))
        return len(payload)

    # -- subscribing ---------------------------------------------------------------
    def subscribe(
        self,
        keyexpr: str | list[str],
        *,
        maxsize: int = 10000,
        decode: bool = True,
        max_bytes: int = DEFAULT_MAX_BYTES,
        max_item_bytes: int | None = None,
        verifier: signing.Verifier | None = None,
        require_signed: bool = False,
    ) -> Inbox:
        """One inbox for ``keyexpr`` (or for every key expression of a list, e.g. the zones
        of a region). ``verifier``: check each sample's signature (``Received.signature``);
        ``require_signed``: refuse, counted, every sample that does not verify under it."""
        exprs = [keyexpr] if isinstance(keyexpr, str) else list(keyexpr)
        inbox = Inbox(maxsize, decode, max_bytes, max_item_bytes, verifier, require_signed)
        inbox._sub = self.session.declare_subscriber(exprs[0], inbox._callback)
        inbox._more = [self.session.declare_subscriber(k, inbox._callback) for k in exprs[1:]]
        self._closeables.append(inbox)
        return inbox

    # -- presence ------------------------------------------------------------------
    def declare_alive(self, scenario: str, role: str, ident: object) -> zenoh.LivelinessToken:
        token = self.session.liveliness().declare_token(keys.alive(scenario, role, ident))
        self._closeables.append(token)
        return token

    def watch_alive(self, scenario: str, role: str = "*") -> PresenceWatch:
        watch = PresenceWatch()
        watch._sub = self.session.liveliness().declare_subscriber(
            keys.alive_all(scenario, role), watch._callback, history=True
        )
        self._closeables.append(watch)
        return watch

    # -- lifecycle -----------------------------------------------------------------
    def close(self) -> None:
        for c in reversed(self._closeables):
            try:
                if isinstance(c, (Inbox, PresenceWatch)):
                    c.close()
                else:
                    c.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub omits "-> None"
            except Exception:
                pass
        self._closeables.clear()
        for pub in self._publishers.values():
            try:
                pub.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub omits "-> None"
            except Exception:
                pass
        self._publishers.clear()
        try:
            self.session.close()  # type: ignore[no-untyped-call]  # zenoh's stub omits "-> None"
        except Exception:
            pass

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


WAIT_NOTE_FIRST_S = 2.0
WAIT_NOTE_EVERY_S = 5.0
"""While a session cannot open (a client whose router is not up yet), say so on stderr after
this long, then every WAIT_NOTE_EVERY_S."""


def _open(zc: zenoh.Config, cfg: BusConfig, endpoints: list[str]) -> zenoh.Session:
    """``zenoh.open`` in a worker thread, so a client blocked on a router that is not up (or
    that refuses it: a locked bus without a certificate) says so every few seconds and still
    stops on the first SIGINT/SIGTERM (``Interrupted``, exit 130); once the router is up the
    session opens as usual. Zenoh's Python API has no cancellable open: the worker is a daemon
    thread, left behind when the process exits."""
    box: dict[str, Any] = {}
    done = threading.Event()

    def work() -> None:
        try:
            box["session"] = zenoh.open(zc)
        except BaseException as err:  # handed to the caller's thread
            box["error"] = err
        finally:
            done.set()

    threading.Thread(target=work, name="zenoh-open", daemon=True).start()
    t0 = time.monotonic()
    note_at = WAIT_NOTE_FIRST_S
    where = ", ".join(endpoints) or "by scouting"
    prog = os.path.basename(sys.argv[0]) or "cp"
    while not done.wait(0.1):
        if signals.stop_requested():
            stopped = Interrupted(f"stopped while waiting for router {where}")
            stopped.abandoned_thread = True
            raise stopped
        waited = time.monotonic() - t0
        if waited >= note_at:
            hint = _wait_hint(cfg, endpoints) if note_at == WAIT_NOTE_FIRST_S else ""
            print(f"{prog}: waiting for router {where} ({waited:.0f} s) ...{hint}", file=sys.stderr, flush=True)
            note_at = (waited // WAIT_NOTE_EVERY_S + 1) * WAIT_NOTE_EVERY_S
    if "error" in box:
        raise box["error"]
    session: zenoh.Session = box["session"]
    return session


def _wait_hint(cfg: BusConfig, endpoints: list[str]) -> str:
    """Why a link may not come up, when the flags say so."""
    if cfg.secure is None and any(e.startswith("tcp/") for e in endpoints):
        return " (a locked router needs a tls/ endpoint and --secure DIR)"
    return ""


@dataclass
class RateMeter:
    """Messages per second over a sliding window (for listeners and progress lines)."""

    window_s: float = 5.0
    stamps: list[float] = field(default_factory=list)

    def tick(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        self.stamps.append(now)
        cut = now - self.window_s
        i = 0
        while i < len(self.stamps) and self.stamps[i] < cut:
            i += 1
        del self.stamps[:i]

    def rate(self, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        recent = [s for s in self.stamps if s >= now - self.window_s]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-9)
