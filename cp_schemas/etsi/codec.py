"""UPER bytes <-> project CPMs: the ETSI CPM codec, with the 1398-byte limit and segmentation.

    spec = asn1.load(asn1_dir)                          # compiled once
    codec = EtsiCodec(spec, GeoContext.from_frame(frame))
    datagrams, deferred = codec.encode_segments(cpm)    # each <= 1398 B
    decoded = codec.decode(datagram)                    # DecodedCpm, constraints checked
    cpm = codec.to_cpm(decoded, seq=0)

Containers are open types (``WrappedCpmContainer``): each is encoded to UPER on its own and
the octets go into the wrapper (asn1tools' representation of an open type), and back.

The bits are written and read by ``cp_schemas.etsi.fastuper`` (straight-line code generated
from the same compiled ASN.1, byte-identical to asn1tools); a message with a shape outside
that fast path (extension additions, ...) goes through asn1tools and is counted in
``EtsiCodec.stats`` by reason. ``fast=False`` uses asn1tools for everything. The perceived object container is written and
read as numpy columns where its shape allows (``cp_schemas.etsi.columns``; ``columns=False``:
always as value dicts).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from functools import lru_cache, partial
from typing import Any

from pydantic import ValidationError

from .. import models
from ..codec import from_validation_error
from ..errors import RejectedInput
from . import convert as cv
from .asn1 import Spec
from .columns import Layout, NoLayout, objects_from_columns
from .fastuper import FastUper, Slow
from .motion import EgoMotion

MAX_SDU = 1398
"""GeoNetworking's maximum SDU (Vanetza ``itsGnMaxSduSize``): a CPM larger cannot be sent."""
MAX_SEGMENTS = 8  # MessageSegmentationInfo: totalMsgNo is CardinalNumber3b (1..8)
PROTOCOL_VERSION = 2  # ItsPduHeader.protocolVersion the CPM V2.1.1 header constraint fixes
MESSAGE_ID_CPM = 14

_TYPES = {
    cv.CONTAINER_VEHICLE: "OriginatingVehicleContainer",
    cv.CONTAINER_RSU: "OriginatingRsuContainer",
    cv.CONTAINER_SENSORS: "SensorInformationContainer",
    cv.CONTAINER_REGIONS: "PerceptionRegionContainer",
    cv.CONTAINER_OBJECTS: "PerceivedObjectContainer",
}


_FAST_TYPES = ("CollectivePerceptionMessage", *_TYPES.values(), "PerceivedObject")


@lru_cache(maxsize=4)
def fast_uper(spec: Spec) -> FastUper:
    """The generated codec for a compiled specification (once per specification)."""
    return FastUper(spec.compiled, _FAST_TYPES)


@lru_cache(maxsize=4)
def column_layout(spec: Spec) -> Layout | None:
    """The object container's column layout for a compiled specification (None: not available)."""
    try:
        return Layout.build(spec.compiled, spec.values_allowed("ObjectClass.vehicleSubClass"))
    except (NoLayout, KeyError, AttributeError, StopIteration, ValueError):
        return None


@dataclass
class CodecStats:
    """How many CPMs the fast codec handled, and which went through asn1tools, by reason.

    ``columns_*``: object containers written/read as columns (``cp_schemas.etsi.columns``);
    ``dicts_decoded``: those read through the generic value dicts instead (another shape).
    """

    fast_encoded: int = 0
    fast_decoded: int = 0
    columns_encoded: int = 0
    columns_decoded: int = 0
    dicts_decoded: int = 0
    asn1tools_encoded: Counter[str] = field(default_factory=Counter)
    asn1tools_decoded: Counter[str] = field(default_factory=Counter)

    def line(self) -> str:
        return (
            f"fast_encoded={self.fast_encoded} fast_decoded={self.fast_decoded} "
            f"asn1tools_encoded={dict(self.asn1tools_encoded)} asn1tools_decoded={dict(self.asn1tools_decoded)} "
            f"object containers: columns_encoded={self.columns_encoded} columns_decoded={self.columns_decoded} "
            f"dicts_decoded={self.dicts_decoded}"
        )


def _reason(e: Exception) -> str:
    return e.reason if isinstance(e, Slow) else f"fast decoder: {type(e).__name__}"


class EtsiRejected(RejectedInput, ValueError):
    """A datagram that is not a usable ETSI CPM; ``reason`` and ``field`` (the ETSI field, or
    the project CPM's field it was turned into) make the counter ``label``."""

    def __init__(self, reason: str, detail: str, field: str = "") -> None:
        super().__init__(f"{reason} at {field}: {detail}" if field else f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail
        self.field = field

    @property
    def label(self) -> str:
        """Counter label, as everywhere in the project: ``reason:field`` (``reason`` when the
        whole datagram is at fault: too large, or not UPER at all)."""
        return f"{self.reason}:{self.field}" if self.field else self.reason


class DecodedCpm:
    """One decoded ETSI CPM (or segment): station, management and its containers by id.

    ``columns``: the perceived objects as columns when the object container was read that way;
    its value dict (``containers[5]``) is then decoded only if someone asks for it.
    """

    def __init__(
        self,
        station_id: int,
        management: cv.Value,
        containers: dict[int, Any],  # containerId -> decoded container value
        segment: tuple[int, int] | None = None,  # (thisMsgNo, totalMsgNo)
        columns: tuple[dict[str, Any], list[int]] | None = None,
        lazy: Any = None,  # () -> containers[5], when ``columns`` stands in for it
    ) -> None:
        self.station_id, self.management, self.segment, self.columns = station_id, management, segment, columns
        self._containers, self._lazy = containers, lazy

    @property
    def containers(self) -> dict[int, Any]:
        if self._lazy is not None:
            self._containers[cv.CONTAINER_OBJECTS], self._lazy = self._lazy(), None
        return self._containers

    def __eq__(self, other: object) -> bool:  # the decoded values (objects as value dicts)
        if not isinstance(other, DecodedCpm):
            return NotImplemented
        mine = (self.station_id, self.management, self.containers, self.segment)
        return mine == (other.station_id, other.management, other.containers, other.segment)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (
            f"DecodedCpm(station_id={self.station_id}, segment={self.segment}, containers={sorted(self._containers)})"
        )

    def get(self, cid: int) -> Any:
        """A container other than the objects' (never decodes the lazy one)."""
        return self._containers.get(cid) if cid != cv.CONTAINER_OBJECTS else self.containers.get(cid)

    def has(self, cid: int) -> bool:
        return cid in self._containers or (cid == cv.CONTAINER_OBJECTS and self._lazy is not None)

    @property
    def reference_time(self) -> int:
        return int(self.management["referenceTime"])


@dataclass
class EtsiCodec:
    spec: Spec
    ctx: cv.GeoContext
    max_bytes: int = MAX_SDU
    motion: EgoMotion = field(default_factory=EgoMotion)
    fast: bool = True
    stats: CodecStats = field(default_factory=CodecStats)
    columns: bool = True  # object containers as columns (``cp_schemas.etsi.columns``) where they fit

    def __post_init__(self) -> None:
        self._c = self.spec.compiled
        self._fast = fast_uper(self.spec) if self.fast else None
        self._vehicle_set = self.spec.values_allowed("ObjectClass.vehicleSubClass")
        self._layout = column_layout(self.spec) if self.fast and self.columns else None

    # -- bits: the fast codec, asn1tools where it declines (the reason is returned) ------------
    def _enc(self, name: str, value: Any) -> tuple[bytes, str | None]:
        if self._fast is None:
            return self._c.encode(name, value, check_types=False), "fast codec off"
        try:
            return self._fast.encode(name, value), None
        except Exception as e:  # Slow, or a value asn1tools is to judge (its result or error is the answer)
            return self._c.encode(name, value, check_types=False), _reason(e)

    def _dec(self, name: str, data: bytes) -> tuple[Any, str | None]:
        if self._fast is None:
            return self._c.decode(name, data, check_constraints=True), "fast codec off"
        try:
            return self._fast.decode(name, data), None
        except Exception as e:  # Slow, or bits the fast decoder finds invalid: asn1tools decides
            return self._c.decode(name, data, check_constraints=True), _reason(e)

    # -- encode ------------------------------------------------------------------------
    def _message(
        self, cpm: models.CPM, ref: cv.Reference, containers: list[tuple[int, Any]], segment: tuple[int, int] | None
    ) -> bytes:
        mgmt = cv.management(cpm, self.ctx, ref)
        if segment is not None:
            mgmt["segmentationInfo"] = {"thisMsgNo": segment[0], "totalMsgNo": segment[1]}
        return self.pack(cpm.header.station_id, mgmt, containers)

    def pack(self, station_id: int, management: cv.Value, containers: list[tuple[int, Any]]) -> bytes:
        """The UPER CPM for ETSI values (the inverse of ``decode``): header, management, containers."""
        # values are typed and in range by construction (units.q_*): asn1tools checks are skipped here;
        # every decoder checks constraints (the tests decode all we send with checks on)
        wrapped, slow = [], None
        for cid, value in containers:
            inner, why = (value, None) if isinstance(value, bytes) else self._enc(_TYPES[cid], value)
            wrapped.append({"containerId": cid, "containerData": inner})
            slow = slow or why
        header = {"protocolVersion": PROTOCOL_VERSION, "messageId": MESSAGE_ID_CPM, "stationId": station_id}
        data, why = self._enc(
            "CollectivePerceptionMessage",
            {"header": header, "payload": {"managementContainer": management, "cpmContainers": wrapped}},
        )
        slow = slow or why
        if slow is None:
            self.stats.fast_encoded += 1
        else:
            self.stats.asn1tools_encoded[slow] += 1
        return bytes(data)

    def _station_container(self, cpm: models.CPM, ref: cv.Reference) -> tuple[int, Any]:
        if cpm.header.station_type == models.StationType.ROAD_SIDE_UNIT:
            return cv.CONTAINER_RSU, {}
        return cv.CONTAINER_VEHICLE, cv.vehicle_container(cpm, self.ctx, ref)

    def encode(self, cpm: models.CPM) -> bytes:
        """One UPER CPM with every object (may exceed ``max_bytes``: see ``encode_segments``)."""
        ref = cv.reference_of(self.ctx, cpm.originating_vehicle.x, cpm.originating_vehicle.y)
        containers = [self._station_container(cpm, ref)]
        if cpm.sensors:
            containers.append((cv.CONTAINER_SENSORS, cv.sensor_container(cpm.sensors)))
        containers.append((cv.CONTAINER_OBJECTS, self._objects(cpm, ref)))
        return self._message(cpm, ref, containers, None)

    def _objects(self, cpm: models.CPM, ref: cv.Reference) -> bytes | cv.Value:
        """The object container: UPER bytes from columns, or the value dict where they decline."""
        if self._layout is not None:
            cols, kinds = cv.object_columns(cpm.objects, self.ctx, ref)
            data = self._layout.encode(cols, kinds, len(kinds))
            if data is not None:
                self.stats.columns_encoded += 1
                return data
        objs = cv.perceived_objects(cpm.objects, self.ctx, ref)
        return cv.object_container(objs, len(objs))

    def encode_segments(
        self, cpm: models.CPM, max_segments: int = MAX_SEGMENTS
    ) -> tuple[list[bytes], list[models.PerceivedObject]]:
        """UPER datagrams, each <= ``max_bytes``, and the objects that did not fit (deferred).

        Objects go in the CPM's order (the caller orders them by inclusion priority); when one
        message cannot hold them all, they are split over up to ``max_segments`` segments
        (ETSI message segmentation: every segment has the management container with
        ``segmentationInfo`` and the originating station container; the first also the
        sensor information container).
        """
        ref = cv.reference_of(self.ctx, cpm.originating_vehicle.x, cpm.originating_vehicle.y)
        station = self._station_container(cpm, ref)
        sensors = [(cv.CONTAINER_SENSORS, cv.sensor_container(cpm.sensors))] if cpm.sensors else []
        whole = self._message(cpm, ref, [station, *sensors, (cv.CONTAINER_OBJECTS, self._objects(cpm, ref))], None)
        if len(whole) <= self.max_bytes:
            return [whole], []
        objs = cv.perceived_objects(cpm.objects, self.ctx, ref)
        sizes = [len(self._enc("PerceivedObject", o)[0]) for o in objs]
        groups: list[list[cv.Value]] = []
        i = 0
        while i < len(objs) and len(groups) < max_segments:
            head = [station, *sensors] if not groups else [station]
            base = (
                len(self._message(cpm, ref, [*head, (cv.CONTAINER_OBJECTS, cv.object_container([], 0))], (1, 1))) + 6
            )  # + length determinants and padding
            take, used = 0, base
            while i + take < len(objs) and used + sizes[i + take] <= self.max_bytes:
                used += sizes[i + take]
                take += 1
            if take == 0:
                break
            groups.append(objs[i : i + take])
            i += take
        out = []
        for k, g in enumerate(groups):
            head = [station, *sensors] if k == 0 else [station]
            seg = (k + 1, len(groups)) if len(groups) > 1 else None
            msg = self._message(cpm, ref, [*head, (cv.CONTAINER_OBJECTS, cv.object_container(g, len(objs)))], seg)
            if len(msg) > self.max_bytes:  # the size bound above is conservative; never send an oversize SDU
                raise AssertionError(f"segment {k + 1} is {len(msg)} B > {self.max_bytes} B")
            out.append(msg)
        return out, list(cpm.objects[i:])

    # -- decode ------------------------------------------------------------------------
    def decode(self, data: bytes) -> DecodedCpm:
        """Decode and check one UPER CPM; EtsiRejected (with a counter reason) on anything else."""
        if len(data) > 65535:
            raise EtsiRejected("too_large", f"{len(data)} B")
        if len(data) >= 6:  # ItsPduHeader: 8 + 8 + 32 bits, the same for every ITS message
            version, message_id = data[0], data[1]
            if message_id != MESSAGE_ID_CPM or version != PROTOCOL_VERSION:
                raise EtsiRejected(
                    "not_cpm_v2",
                    f"messageId {message_id}, protocolVersion {version} "
                    f"(a CPM V2 has {MESSAGE_ID_CPM}, {PROTOCOL_VERSION})",
                    "header.messageId" if message_id != MESSAGE_ID_CPM else "header.protocolVersion",
                )
        columns, lazy = None, None
        try:
            msg, slow = self._dec("CollectivePerceptionMessage", data)
            h = msg["header"]
            containers: dict[int, Any] = {}
            for w in msg["payload"]["cpmContainers"]:
                cid = w["containerId"]
                if cid in containers or (cid == cv.CONTAINER_OBJECTS and lazy is not None):
                    raise EtsiRejected("duplicate_container", f"container {cid} twice", f"payload.cpmContainers.{cid}")
                if cid == cv.CONTAINER_OBJECTS and self._layout is not None:
                    columns = self._layout.decode(w["containerData"])
                    if columns is not None:
                        lazy = partial(self._lazy_objects, w["containerData"])
                        continue
                    self.stats.dicts_decoded += 1
                if cid in _TYPES:
                    containers[cid], why = self._dec(_TYPES[cid], w["containerData"])
                    slow = slow or why
        except EtsiRejected:
            raise
        except Exception as e:
            raise EtsiRejected("malformed_uper", f"{type(e).__name__}: {str(e)[:200]}") from None
        if slow is None:
            self.stats.fast_decoded += 1
        else:
            self.stats.asn1tools_decoded[slow] += 1
        if columns is not None:
            self.stats.columns_decoded += 1
        seg = msg["payload"]["managementContainer"].get("segmentationInfo")
        return DecodedCpm(
            h["stationId"],
            msg["payload"]["managementContainer"],
            containers,
            (seg["thisMsgNo"], seg["totalMsgNo"]) if seg else None,
            columns,
            lazy,
        )

    def _lazy_objects(self, data: bytes) -> Any:
        return self._dec(_TYPES[cv.CONTAINER_OBJECTS], data)[0]

    def to_cpm(
        self,
        d: DecodedCpm,
        *,
        seq: int,
        source: models.SourceKind = models.SourceKind.REAL,
        extra_objects: list[cv.Value] | None = None,
    ) -> tuple[models.CPM, dict[str, int]]:
        """The project CPM for a decoded ETSI CPM, and the objects dropped by reason."""
        from . import units

        try:
            ref = cv.reference_back(self.ctx, d.management)
            t_ns = units.utc_ns(d.reference_time) - self.ctx.utc_offset_ns
        except cv.Dropped as e:
            raise EtsiRejected(e.reason, str(e), e.field) from None
        if t_ns < 0:
            raise EtsiRejected(
                "before_run",
                f"reference time {d.reference_time} is before the run's clock starts",
                "managementContainer.referenceTime",
            )
        ego = cv.ego_back(self.ctx, d.management, d.get(cv.CONTAINER_VEHICLE), ref)
        vx, vy, yaw_rate = self.motion.update(d.station_id, t_ns, ego["x"], ego["y"], ego["yaw"])
        if d.columns is not None and not extra_objects:
            objects, dropped = objects_from_columns(*d.columns, self.ctx, ref)
        else:
            raw = list((d.containers.get(cv.CONTAINER_OBJECTS) or {}).get("perceivedObjects", []))
            objects, dropped = cv.objects_back(raw + (extra_objects or []), self.ctx, ref, self._vehicle_set)
        station_type = (
            models.StationType.ROAD_SIDE_UNIT if d.has(cv.CONTAINER_RSU) else models.StationType.PASSENGER_CAR
        )
        try:  # one validation of the whole message, so an error names its full path
            cpm = models.CPM.model_validate(
                {
                    "header": {
                        "station_id": d.station_id,
                        "station_type": station_type,
                        "generation_time_ns": t_ns,
                        "seq": seq % 2**32,
                    },
                    "source": source,
                    "originating_vehicle": {"vx": vx, "vy": vy, "yaw_rate": yaw_rate, **ego},
                    "sensors": cv.sensors_back(d.get(cv.CONTAINER_SENSORS) or []),
                    "objects": objects[: models.MAX_OBJECTS],
                }
            )
        except ValidationError as e:  # what the project's contract refuses, named by its field
            rej = from_validation_error(e)
            raise EtsiRejected(rej.reason, rej.detail, rej.field) from None
        return cpm, dropped
