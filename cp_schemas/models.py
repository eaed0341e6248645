"""The wire contract: every message on the bus, as strict pydantic v2 models.

These models are the single source of truth for the wire format and for the JSON
Schemas written into MCAP logs (``Model.model_json_schema()``). They are modelled on
ETSI TS 103 324 (Collective Perception Message): a management/header part, an
originating-vehicle container, a sensor-information container and a perceived-object
container, with the fields the fusion algorithm needs at least.

Strictness is deliberate: a message is a claim by another station, possibly faulty or
hostile. Every float must be finite and in a physical range, every list is bounded, and
unknown fields are rejected, so a bad message fails validation with a reason that names
the field instead of poisoning the fusion downstream.
"""

from __future__ import annotations

import base64
import math
from enum import IntEnum
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .numbering import ObjectClass as ObjectClass  # ETSI's numbers, part of this contract
from .numbering import StationType as StationType

PROTOCOL_VERSION = 2
"""Version of this contract. Receivers reject any other value (see ``Header``).

2: ``ObjectClass`` numbered as ETSI's classes; the scenario's WGS84 origin on ``cp/<s>/map``
(``cp_schemas.mapframe.MapFrame``). 1: first release (local frame only, coarse classes)."""

MAX_OBJECTS = 255  # ETSI TS 103 324: perceived object container, at most 255 objects
MAX_SENSORS = 128  # ETSI TS 103 324: sensor information container, at most 128 sensors
MAX_VEHICLES = 5000  # ground truth: bounded so a hostile truth message cannot eat memory
MAX_OCCLUDERS = 2000
MAX_POLYGON_POINTS = 512
MAX_GRID_CELLS = 4096 * 4096
MAX_AGENTS = 1024

# Physical bounds. Wide enough for any real scene, narrow enough to catch unit mistakes
# (a longitude passed as metres, km/h passed as m/s, degrees passed as radians).
COORD = 1.0e6  # metres from the local origin
SPEED = 120.0  # m/s (432 km/h)
YAW_RATE = 20.0  # rad/s
ANGLE = 2.0 * math.pi + 1e-9


def _finite(lo: float, hi: float, **kw: Any) -> object:
    return Field(ge=lo, le=hi, allow_inf_nan=False, **kw)


Coord = Annotated[float, _finite(-COORD, COORD, description="metres, local ENU map frame")]
Speed = Annotated[float, _finite(-SPEED, SPEED, description="m/s, map frame")]
Yaw = Annotated[float, _finite(-ANGLE, ANGLE, description="radians, CCW from +x (east)")]
Std = Annotated[float, _finite(0.0, 1.0e3, description="standard deviation, same unit as the value")]
Size = Annotated[float, _finite(0.0, 100.0, description="metres")]
Prob = Annotated[float, _finite(0.0, 1.0)]
StampNs = Annotated[int, Field(ge=0, lt=2**63, description="nanoseconds on the run's clock")]
U32 = Annotated[int, Field(ge=0, lt=2**32)]


class Strict(BaseModel):
    """Base for all wire models: unknown fields rejected, no NaN/inf anywhere."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=False)


class SourceKind(IntEnum):
    """Where an agent's perception comes from (not ETSI; for hybrid-test bookkeeping)."""

    VIRTUAL = 0
    REAL = 1
    REPLAY = 2


class Header(Strict):
    """ITS PDU header + CPM management container.

    ``generation_time_ns`` is set once, when the message is generated. A sender that
    delays a message keeps this stamp, so every receiver can measure the message's age.
    ``seq`` increases by one per generated message (also for messages the sender then
    drops), so receivers can count loss, duplicates and reordering.
    """

    protocol_version: int = Field(PROTOCOL_VERSION, description="must equal PROTOCOL_VERSION")
    station_id: U32
    station_type: StationType = StationType.PASSENGER_CAR
    generation_time_ns: StampNs
    seq: U32

    @field_validator("protocol_version")
    @classmethod
    def _version(cls, v: int) -> int:
        if v != PROTOCOL_VERSION:
            raise ValueError(f"unsupported protocol version {v} (this build speaks {PROTOCOL_VERSION})")
        return v


class OriginatingVehicle(Strict):
    """The sender's own state (ETSI originating vehicle container), its reference point
    is the vehicle centre. Confidences are one-sigma standard deviations."""

    x: Coord
    y: Coord
    vx: Speed = 0.0
    vy: Speed = 0.0
    yaw: Yaw = 0.0
    yaw_rate: Annotated[float, _finite(-YAW_RATE, YAW_RATE)] = 0.0
    x_std: Std = 0.0
    y_std: Std = 0.0
    yaw_std: Annotated[float, _finite(0.0, ANGLE)] = 0.0
    speed_std: Std = 0.0
    length: Size = 4.5
    width: Size = 1.8


class SensorInfo(Strict):
    """One sensor (ETSI sensor information container): its field of view and mounting
    in the vehicle frame (x forward, y left, yaw CCW)."""

    sensor_id: Annotated[int, Field(ge=0, le=255)] = 0
    sensor_type: Literal["lidar", "radar", "camera", "fusion", "other"] = "fusion"
    fov_deg: Annotated[float, _finite(0.0, 360.0)] = Field(360.0, gt=0.0)
    range_m: Annotated[float, _finite(0.0, 1000.0)] = Field(50.0, gt=0.0)
    mount_x: Annotated[float, _finite(-50.0, 50.0)] = 0.0
    mount_y: Annotated[float, _finite(-50.0, 50.0)] = 0.0
    mount_yaw: Yaw = 0.0


class PerceivedObject(Strict):
    """One perceived object (ETSI perceived object container), in the map frame."""

    object_id: Annotated[int, Field(ge=0, le=65535)]
    x: Coord
    y: Coord
    vx: Speed = 0.0
    vy: Speed = 0.0
    yaw: Yaw = 0.0
    length: Size = 4.5
    width: Size = 1.8
    x_std: Std = 0.0
    y_std: Std = 0.0
    existence_confidence: Prob = 1.0
    classification: ObjectClass = ObjectClass.VEHICLE
    measurement_age_ms: Annotated[int, Field(ge=-2048, le=2047)] = Field(
        0, description="ETSI measurementDeltaTime: measurement time minus generation time, ms"
    )


class CPM(Strict):
    """Collective Perception Message (modelled on ETSI TS 103 324)."""

    header: Header
    source: SourceKind = SourceKind.VIRTUAL
    originating_vehicle: OriginatingVehicle
    sensors: list[SensorInfo] = Field(default_factory=lambda: [SensorInfo()], max_length=MAX_SENSORS)
    objects: list[PerceivedObject] = Field(default_factory=list, max_length=MAX_OBJECTS)


class AgentView(Strict):
    """What one connected vehicle perceives in one simulation step (simulator -> agent).

    The agent process turns a stream of views into CPMs, applying its own rate, delay,
    jitter and loss. Same containers as a CPM, without the header's sequencing.
    """

    station_id: U32
    time_ns: StampNs
    source: SourceKind = SourceKind.VIRTUAL
    ego: OriginatingVehicle
    sensors: list[SensorInfo] = Field(default_factory=lambda: [SensorInfo()], max_length=MAX_SENSORS)
    objects: list[PerceivedObject] = Field(default_factory=list, max_length=MAX_OBJECTS)


# --- foxglove.Grid-compatible layout -------------------------------------------------


class Time(Strict):
    """foxglove time: seconds + nanoseconds."""

    sec: Annotated[int, Field(ge=0, lt=2**32)]
    nsec: Annotated[int, Field(ge=0, lt=1_000_000_000)]

    @classmethod
    def from_ns(cls, ns: int) -> Time:
        return cls(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def to_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nsec


class Vector2(Strict):
    x: Annotated[float, _finite(-COORD, COORD)]
    y: Annotated[float, _finite(-COORD, COORD)]


class Vector3(Strict):
    x: Annotated[float, _finite(-COORD, COORD)] = 0.0
    y: Annotated[float, _finite(-COORD, COORD)] = 0.0
    z: Annotated[float, _finite(-COORD, COORD)] = 0.0


class Quaternion(Strict):
    x: Annotated[float, _finite(-1.0, 1.0)] = 0.0
    y: Annotated[float, _finite(-1.0, 1.0)] = 0.0
    z: Annotated[float, _finite(-1.0, 1.0)] = 0.0
    w: Annotated[float, _finite(-1.0, 1.0)] = 1.0


class Pose(Strict):
    position: Vector3 = Field(default_factory=Vector3)
    orientation: Quaternion = Field(default_factory=Quaternion)


class NumericType(IntEnum):
    """foxglove.NumericType."""

    UNKNOWN = 0
    UINT8 = 1
    INT8 = 2
    UINT16 = 3
    INT16 = 4
    UINT32 = 5
    INT32 = 6
    FLOAT32 = 7
    FLOAT64 = 8


NUMERIC_SIZE = {
    NumericType.UINT8: 1,
    NumericType.INT8: 1,
    NumericType.UINT16: 2,
    NumericType.INT16: 2,
    NumericType.UINT32: 4,
    NumericType.INT32: 4,
    NumericType.FLOAT32: 4,
    NumericType.FLOAT64: 8,
}


class PackedElementField(Strict):
    name: Annotated[str, Field(max_length=64)]
    offset: Annotated[int, Field(ge=0, le=1024)]
    type: NumericType


class FoxgloveGrid(Strict):
    """Exactly the field layout of ``foxglove.Grid`` (JSON encoding: data is base64).

    Row 0 is at the grid pose's origin and rows grow along +y; columns along +x.
    """

    timestamp: Time
    frame_id: Annotated[str, Field(max_length=128)] = "map"
    pose: Pose = Field(default_factory=Pose)
    column_count: Annotated[int, Field(ge=1, le=4096)]
    cell_size: Vector2
    row_stride: Annotated[int, Field(ge=1)]
    cell_stride: Annotated[int, Field(ge=1, le=1024)]
    fields: list[PackedElementField] = Field(min_length=1, max_length=16)
    data: str = Field(description="base64 of row-major cell data")

    @model_validator(mode="after")
    def _layout(self) -> FoxgloveGrid:
        if self.row_stride < self.column_count * self.cell_stride:
            raise ValueError("row_stride smaller than column_count * cell_stride")
        for f in self.fields:
            if f.offset + NUMERIC_SIZE.get(f.type, 1) > self.cell_stride:
                raise ValueError(f"field {f.name!r} does not fit in cell_stride")
        # base64 length: 4 chars per 3 bytes; reject before decoding anything huge.
        max_bytes = MAX_GRID_CELLS * self.cell_stride
        if len(self.data) > (max_bytes * 4) // 3 + 4:
            raise ValueError("grid data too large")
        n = len(self.data) * 3 // 4 - self.data[-2:].count("=")
        if n % self.row_stride != 0:
            raise ValueError(f"data length {n} is not a multiple of row_stride {self.row_stride}")
        return self

    @property
    def row_count(self) -> int:
        n = len(self.data) * 3 // 4 - self.data[-2:].count("=")
        return n // self.row_stride

    def raw(self) -> bytes:
        return base64.b64decode(self.data, validate=True)


class InputRef(Strict):
    """One CPM a fusion step used: enough to find it again in a log and redo the step."""

    station_id: U32
    seq: U32
    generation_time_ns: StampNs


class RegionHeader(Strict):
    """Header for server outputs: who made it, for which region, when, which inputs.

    ``inputs`` names the exact CPMs fused in this step, so a recorded run can be recomputed
    bit for bit from its log (``cp-log reproduce``) whatever the network timing was.
    """

    protocol_version: int = PROTOCOL_VERSION
    region: Annotated[str, Field(max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")] = "main"
    generation_time_ns: StampNs
    seq: U32
    agents: list[U32] = Field(default_factory=list, max_length=MAX_AGENTS)
    inputs: list[InputRef] = Field(default_factory=list, max_length=MAX_AGENTS)

    @field_validator("protocol_version")
    @classmethod
    def _version(cls, v: int) -> int:
        return Header._version(v)


class FusedGrid(Strict):
    """The fused probabilistic occupancy grid: field ``occupancy`` = P(A=1), float32."""

    header: RegionHeader
    grid: FoxgloveGrid
    tracking: Literal["reset", "predict"] = "reset"


class UncertaintyMap(Strict):
    """Cells whose occupancy is neither clearly occupied nor clearly free.

    Field ``uncertain`` (uint8: 1 where |p - 0.5| < band). ``band`` is that half-width.
    """

    header: RegionHeader
    grid: FoxgloveGrid
    band: Annotated[float, _finite(0.0, 0.5)]
    uncertain_fraction: Prob


class Conflict(Strict):
    """Conflicting cells between one agent and one other."""

    other: U32
    cells: Annotated[int, Field(ge=0)]


class AgentReliability(Strict):
    """Reliability indicators for one agent (paper §III-C)."""

    station_id: U32
    age_ms: Annotated[float, _finite(-1e7, 1e7)] = 0.0
    position_std_m: Annotated[float, _finite(0.0, 1e6)]
    localization_reliable: bool
    self_contradicting_objects: Annotated[int, Field(ge=0)] = 0
    self_contradicting_cells: Annotated[int, Field(ge=0)] = 0
    unseen_by_others_cells: Annotated[int, Field(ge=0)] = Field(0, description="check 2.1")
    unseen_one_vs_one: Annotated[int, Field(ge=0)] = 0
    unseen_one_vs_more: Annotated[int, Field(ge=0)] = 0
    disagreement_cells: Annotated[int, Field(ge=0)] = Field(0, description="check 2.2")
    disagreement_one_vs_one: Annotated[int, Field(ge=0)] = 0
    disagreement_one_vs_more: Annotated[int, Field(ge=0)] = 0
    against: list[Conflict] = Field(default_factory=list, max_length=MAX_AGENTS)
    trust: Prob = 1.0
    summary: Annotated[str, Field(max_length=4096)] = ""


class InputHealth(Strict):
    """What the server received and rejected since start (counts by reason)."""

    received: Annotated[int, Field(ge=0)] = 0
    accepted: Annotated[int, Field(ge=0)] = Field(0, description="CPMs that passed validation and admission "
                                                  "and were no duplicate")
    rejected: dict[str, int] = Field(default_factory=dict)
    stale: Annotated[int, Field(ge=0)] = 0
    duplicates: Annotated[int, Field(ge=0)] = 0
    out_of_order: Annotated[int, Field(ge=0)] = 0
    evicted: Annotated[int, Field(ge=0)] = Field(0, description="stations whose state was dropped for silence")
    dropped: dict[str, int] = Field(default_factory=dict, description="messages dropped before decoding, by "
                                    "cause (receive queue full of items or bytes, oversize payload)")
    errors: dict[str, int] = Field(default_factory=dict, description="the server's own failures, by stage:type")
    dropped_senders: dict[str, int] = Field(default_factory=dict, description="the keys that lost most "
                                            "messages to drops (at most 8): who floods")
    agents_alive: list[U32] = Field(default_factory=list, max_length=MAX_AGENTS)
    agents_gone: list[U32] = Field(default_factory=list, max_length=MAX_AGENTS)


class ReliabilityReport(Strict):
    header: RegionHeader
    agents: list[AgentReliability] = Field(default_factory=list, max_length=MAX_AGENTS)
    uncertain_fraction: Prob = 0.0
    fov_coverage: Prob = 0.0
    inputs: InputHealth = Field(default_factory=InputHealth)
    timings_ms: dict[str, Annotated[float, _finite(0.0, 1e7)]] = Field(default_factory=dict)
    config_json: Annotated[str, Field(max_length=16384)] = Field(
        "", description="the server's ServerConfig as JSON, so a log says how it was fused")


# --- ground truth and clock ----------------------------------------------------------


class VehicleState(Strict):
    """One vehicle's true state (centre reference point)."""

    vehicle_id: Annotated[str, Field(max_length=128)]
    station_id: U32 | None = Field(None, description="set for connected vehicles")
    x: Coord
    y: Coord
    yaw: Yaw
    vx: Speed = 0.0
    vy: Speed = 0.0
    length: Size
    width: Size
    connected: bool = False
    real: bool = Field(False, description="mirrored from a real vehicle (hybrid mode)")


class Occluder(Strict):
    """A static occluder (building, wall) as a closed polygon in the map frame."""

    occluder_id: Annotated[str, Field(max_length=128)]
    points: list[tuple[Coord, Coord]] = Field(min_length=3, max_length=MAX_POLYGON_POINTS)


class GroundTruth(Strict):
    """The world as it is, one frame. Occluders are sent with every frame so that a late
    joiner (or a replay started mid-log) has them without a separate latched topic."""

    protocol_version: int = PROTOCOL_VERSION
    time_ns: StampNs
    step: Annotated[int, Field(ge=0)]
    vehicles: list[VehicleState] = Field(default_factory=list, max_length=MAX_VEHICLES)
    occluders: list[Occluder] = Field(default_factory=list, max_length=MAX_OCCLUDERS)

    @field_validator("protocol_version")
    @classmethod
    def _version(cls, v: int) -> int:
        return Header._version(v)


class TruthGrid(Strict):
    """The ground-truth occupancy grid: vehicle footprints rasterized (field ``occupied``,
    uint8 0/1), with the cell rule the fusion core uses. Published by the simulator beside
    ``GroundTruth`` so evaluators and viewers need not rasterize themselves."""

    protocol_version: int = PROTOCOL_VERSION
    time_ns: StampNs
    step: Annotated[int, Field(ge=0)]
    grid: FoxgloveGrid

    @field_validator("protocol_version")
    @classmethod
    def _version(cls, v: int) -> int:
        return Header._version(v)


class Clock(Strict):
    """Simulation clock. ``time_ns`` is the run's clock; ``wall_time_ns`` is UTC."""

    time_ns: StampNs
    wall_time_ns: StampNs
    step: Annotated[int, Field(ge=0)]
    step_length_s: Annotated[float, _finite(0.0, 10.0)]
    pace: Literal["lockstep", "realtime"] = "lockstep"
    rt_factor: Annotated[float, _finite(0.0, 1000.0)] = 1.0


WIRE_MODELS: tuple[type[Strict], ...] = (
    CPM,
    AgentView,
    FusedGrid,
    UncertaintyMap,
    ReliabilityReport,
    GroundTruth,
    TruthGrid,
    Clock,
)
"""Every top-level message type on the bus."""
