"""The OBU bridge: ETSI UPER CPMs on UDP <-> the project's CPMs on the bus.

In  (``UplinkFromObu``): one UPER CPM per datagram, as an OBU stack (Vanetza-style UDP socket)
    hands them over -> decoded, constraint-checked, segments joined, converted with the map
    origin -> ``cp/<s>/cpm/<station>`` with ``source = REAL``. Bad datagrams are counted by reason.
Out (``DownlinkToObu``): every virtual agent's CPM on ``cp/<s>/cpm/*`` -> ETSI object-inclusion
    rules per station -> UPER, segmented so each datagram is <= 1398 B -> sent to the OBU. Objects
    that fit in no segment are deferred (counted) and are due again in the station's next CPM.
CPMs that came in from the OBU (``source = REAL``) are not sent back out.
"""

from __future__ import annotations

import logging
import re
import socket
import threading
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass, field

from cp_schemas import codec, keys, models
from cp_schemas.etsi.codec import MAX_SEGMENTS, DecodedCpm, EtsiCodec, EtsiRejected

from ..generation import EtsiInclusion

MAX_STATIONS = 1024  # per-station state is capped; the least recently heard station is evicted


@dataclass
class Counts:
    """What a bridge direction did, for the status line and for tests."""

    received: int = 0
    published: int = 0
    sent: int = 0
    segmented: int = 0
    deferred_objects: int = 0
    max_bytes: int = 0
    rejected: Counter = field(default_factory=Counter)
    dropped_objects: Counter = field(default_factory=Counter)

    def line(self) -> str:
        rej = dict(self.rejected)
        drop = dict(self.dropped_objects)
        return (
            f"received={self.received} published={self.published} sent={self.sent} segmented={self.segmented} "
            f"deferred_objects={self.deferred_objects} max_bytes={self.max_bytes} rejected={rej}"
            + (f" dropped_objects={drop}" if drop else "")
        )


class _Lru(OrderedDict):
    def touch(self, key, default):
        if key in self:
            self.move_to_end(key)
            return self[key]
        self[key] = default
        while len(self) > MAX_STATIONS:
            self.popitem(last=False)
        return default


REFERENCE_TIME = "managementContainer.referenceTime"
SEGMENTATION = "managementContainer.segmentationInfo"
_PATH = re.compile(r"^[A-Za-z][\w.]{0,120}$")


def _label(e: Exception) -> str:
    """``reason:field`` of a CPM the downlink cannot encode: the field the error names
    (``unrepresentable:sensors.range_m``), or the ASN.1 path an asn1tools error starts with."""
    reason = {"Unrepresentable": "unrepresentable", "Dropped": getattr(e, "reason", "")}.get(
        type(e).__name__, "not_encodable"
    )
    where = getattr(e, "field", "") or str(e).split(":", 1)[0].strip()
    return f"{reason}:{where}" if _PATH.match(where) else reason


class UplinkFromObu:
    """UDP (UPER CPMs) -> bus. Runs its own receive thread."""

    def __init__(
        self,
        bus,
        scenario: str,
        etsi: EtsiCodec,
        bind: str,
        port: int,
        log: logging.Logger,
        segment_timeout_s: float = 0.3,
    ) -> None:
        self.bus, self.scenario, self.etsi, self.log = bus, scenario, etsi, log
        self.counts = Counts()
        self.segment_timeout_s = segment_timeout_s
        self._seq: _Lru = _Lru()
        self._last_time: _Lru = _Lru()
        self._parts: dict[tuple[int, int], tuple[float, dict[int, DecodedCpm]]] = {}
        self.sock = socket.socket(socket.AF_INET6 if ":" in bind else socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((bind, port))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="etsi-uplink", daemon=True)
        self._warned: Counter = Counter()
        self._tokens: OrderedDict[int, object] = OrderedDict()

    def _present(self, station_id: int) -> None:
        """The OBU station's liveliness token on the bus (the bridge speaks for it, as cp-agent
        does for a virtual one): cp-fusion keeps state only for stations with a token. Capped
        like the other per-station state; the least recently heard station's token goes."""
        if station_id in self._tokens:
            self._tokens.move_to_end(station_id)
            return
        self._tokens[station_id] = self.bus.declare_alive(self.scenario, "agent", station_id)
        while len(self._tokens) > MAX_STATIONS:
            _, token = self._tokens.popitem(last=False)
            try:
                token.undeclare()  # type: ignore[attr-defined]
            except Exception:
                pass

    def start(self) -> None:
        self._thread.start()

    def _reject(self, rej: EtsiRejected, where: str) -> None:
        label = rej.label  # reason:field, as every rejection of the project
        self.counts.rejected[label] += 1
        self._warned[label] += 1
        if self._warned[label] <= 5:
            self.log.warning(
                "ETSI datagram rejected [%s] from %s: %s — %d so far, still running",
                label,
                where,
                rej.detail,
                self.counts.rejected[label],
            )

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, peer = self.sock.recvfrom(65535)
            except TimeoutError:
                self._expire_segments()
                continue
            except OSError:
                break
            self.handle(data, f"{peer[0]}:{peer[1]}")

    def handle(self, data: bytes, where: str = "-") -> None:
        """One datagram: decode, join segments, convert, publish (never raises)."""
        self.counts.received += 1
        try:
            d = self.etsi.decode(data)
        except EtsiRejected as e:
            self._reject(e, where)
            return
        if d.segment is not None and d.segment[1] > 1:
            joined = self._join(d, where)
            if joined is None:
                return
            d = joined
        last = self._last_time.get(d.station_id)
        if last is not None and d.reference_time <= last:
            self._reject(
                EtsiRejected(
                    "out_of_order" if d.reference_time < last else "duplicate_time",
                    f"station {d.station_id} reference time {d.reference_time} after {last}",
                    REFERENCE_TIME,
                ),
                where,
            )
            return
        seq = self._seq.touch(d.station_id, 0)
        try:
            cpm, dropped = self.etsi.to_cpm(d, seq=seq, source=models.SourceKind.REAL)
        except EtsiRejected as e:
            self._reject(e, where)
            return
        self._last_time.touch(d.station_id, d.reference_time)
        self._last_time[d.station_id] = d.reference_time
        self._seq[d.station_id] = seq + 1
        self.counts.dropped_objects.update(dropped)
        self._present(cpm.header.station_id)
        self.bus.publish(keys.cpm(self.scenario, cpm.header.station_id), codec.encode(cpm))
        self.counts.published += 1

    def _join(self, d: DecodedCpm, where: str) -> DecodedCpm | None:
        this, total = d.segment  # type: ignore[misc]
        key = (d.station_id, d.reference_time)
        if key not in self._parts and len(self._parts) >= MAX_STATIONS:
            self._reject(EtsiRejected("segment_buffer_full", "too many CPMs waiting for segments", SEGMENTATION), where)
            return None
        started, parts = self._parts.setdefault(key, (time.monotonic(), {}))
        parts[this] = d
        if len(parts) < total:
            return None
        del self._parts[key]
        first = parts.get(1, d)
        objects = []
        for k in sorted(parts):
            objects += list((parts[k].containers.get(5) or {}).get("perceivedObjects", []))
        containers = dict(first.containers)
        for k in sorted(parts):
            for cid, value in parts[k].containers.items():
                containers.setdefault(cid, value)
        containers[5] = {"numberOfPerceivedObjects": len(objects), "perceivedObjects": objects}
        return DecodedCpm(d.station_id, first.management, containers, None)

    def _expire_segments(self) -> None:
        now = time.monotonic()
        for key, (started, parts) in list(self._parts.items()):
            if now - started > self.segment_timeout_s:
                del self._parts[key]
                self._reject(
                    EtsiRejected(
                        "incomplete_segments",
                        f"station {key[0]}: {len(parts)} segment(s) of a CPM, the rest never came",
                        SEGMENTATION,
                    ),
                    "-",
                )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()


class DownlinkToObu:
    """Bus (virtual agents' CPMs) -> UPER datagrams to the OBU."""

    def __init__(
        self,
        bus,
        scenario: str,
        etsi: EtsiCodec,
        address: tuple[str, int],
        log: logging.Logger,
        *,
        etsi_rules: bool = True,
        max_segments: int = MAX_SEGMENTS,
        stations: set[int] | None = None,
    ) -> None:
        self.etsi, self.address, self.log = etsi, address, log
        self.etsi_rules, self.max_segments, self.stations = etsi_rules, max_segments, stations
        self.counts = Counts()
        self._inclusion: _Lru = _Lru()
        self.sock = socket.socket(socket.AF_INET6 if ":" in address[0] else socket.AF_INET, socket.SOCK_DGRAM)
        self._inbox = bus.subscribe(keys.all_of(scenario, "cpm"), maxsize=10000)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="etsi-downlink", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            r = self._inbox.get(timeout=0.2)
            if r is None:
                continue
            if not r.ok:
                self.counts.rejected[r.rejected.label if r.rejected else "undecodable"] += 1
                continue
            if isinstance(r.msg, models.CPM):
                self.send(r.msg)

    def send(self, cpm: models.CPM) -> list[bytes]:
        """Encode one CPM for the OBU and send it (never raises; returns the datagrams)."""
        if cpm.source == models.SourceKind.REAL:
            return []  # came from a real station (maybe through this bridge): no echo
        sid = cpm.header.station_id
        if self.stations is not None and sid not in self.stations:
            return []
        self.counts.received += 1
        objects = cpm.objects
        inc: EtsiInclusion | None = None
        if self.etsi_rules:
            inc = self._inclusion.touch(sid, EtsiInclusion())
            objects = inc.select(cpm.header.generation_time_ns, cpm.objects)
            if not inc.sensors_due(cpm.header.generation_time_ns):
                cpm = cpm.model_copy(update={"sensors": []})
        try:
            datagrams, deferred = self.etsi.encode_segments(
                cpm.model_copy(update={"objects": objects}), self.max_segments
            )
        except Exception as e:  # a CPM ETSI cannot carry (or asn1tools refuses): counted, never fatal
            reason = _label(e)
            self.counts.rejected[reason] += 1
            if self.counts.rejected[reason] <= 5:  # then only counted, in the status line
                self.log.warning(
                    "CPM of station %d not sendable as ETSI [%s]: %s — %d so far, still running",
                    sid,
                    reason,
                    e,
                    self.counts.rejected[reason],
                )
            return []
        if inc is not None:
            inc.defer(deferred)
        self.counts.deferred_objects += len(deferred)
        self.counts.segmented += int(len(datagrams) > 1)
        for d in datagrams:
            try:
                self.sock.sendto(d, self.address)
            except OSError as e:
                self.counts.rejected["send_error"] += 1
                if self.counts.rejected["send_error"] <= 5:
                    self.log.warning("send to %s:%d failed: %s", *self.address, e)
                continue
            self.counts.sent += 1
            self.counts.max_bytes = max(self.counts.max_bytes, len(d))
        return datagrams

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._inbox.close()
        self.sock.close()
