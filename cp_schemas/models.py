"""The wire contract: every message on the bus, as strict pydantic v2 models.

These models are the single source of truth for the wire format and for the JSON
Schemas written into MCAP logs (``Model.model_json_schema()``, flattened for Foxglove by
``jsonschema_flat``). They are modelled on
ETSI TS 103 324 (Collective Perception Message): a management/header part, an
originating-vehicle container, a sensor-information container and a perceived-object
container, with the fields the fusion algorithm needs at least.

Strictness is deliberate: a message is a claim by another station, possibly faulty or
hostile. Every float must be finite and in a physical range, every list is bounded, and
unknown fields are rejected, so a bad message fails validation with a reason that names
the field instead of poisoning the fusion downstream.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Annotated, Any, Literal

from pydantic import (
    Field,
    SerializerFunctionWrapHandler,
    field_validator,
    model_serializer,
)

from .grid_layout import NUMERIC_SIZE, NumericType, PackedElementField, Pose, Time, Vector2, Vector3
from .grids import FoxgloveGrid
from .numbering import ObjectClass, StationType  # ETSI's numbers, part of this contract
from .strict import (
    ANGLE,
    COORD,
    MAX_AGENTS,
    MAX_OBJECTS,
    MAX_OCCLUDERS,
    MAX_POLYGON_POINTS,
    MAX_SENSORS,
    MAX_VEHICLES,
    PROTOCOL_VERSION,
    SPEED,
    U32,
    YAW_RATE,
    Coord,
    Prob,
    Size,
    Speed,
    StampNs,
    Std,
    Strict,
    Yaw,
    finite_field,
)

# The messages of the contract, and the names of its other modules that users reach through
# ``models`` (enums, limits and grid layouts a message field is typed with).
__all__ = [
    "SourceKind",
    "Header",
    "OriginatingVehicle",
    "SensorInfo",
    "PerceivedObject",
    "CPM",
    "AgentView",
    "InputRef",
    "RegionHeader",
    "FusedGrid",
    "UncertaintyMap",
    "Conflict",
    "AgentReliability",
    "InputHealth",
    "ReliabilityReport",
    "VehicleState",
    "Point2",
    "Occluder",
    "GroundTruth",
    "TruthGrid",
    "Clock",
    "NUMERIC_SIZE",
    "NumericType",
    "PackedElementField",
    "Pose",
    "Time",
    "Vector2",
    "Vector3",
    "FoxgloveGrid",
    "ObjectClass",
    "StationType",
    "ANGLE",
    "COORD",
    "MAX_AGENTS",
    "MAX_OBJECTS",
    "MAX_POLYGON_POINTS",
    "MAX_SENSORS",
    "MAX_VEHICLES",
    "PROTOCOL_VERSION",
    "SPEED",
    "YAW_RATE",
    "Strict",
]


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
    yaw_rate: Annotated[float, finite_field(-YAW_RATE, YAW_RATE)] = 0.0
    x_std: Std = 0.0
    y_std: Std = 0.0
    yaw_std: Annotated[float, finite_field(0.0, ANGLE)] = 0.0
    speed_std: Std = 0.0
    length: Size = 4.5
    width: Size = 1.8


class SensorInfo(Strict):
    """One sensor (ETSI sensor information container): its field of view and mounting
    in the vehicle frame (x forward, y left, yaw CCW)."""

    sensor_id: Annotated[int, Field(ge=0, le=255)] = 0
    sensor_type: Literal["lidar", "radar", "camera", "fusion", "other"] = "fusion"
    fov_deg: Annotated[float, finite_field(0.0, 360.0)] = Field(360.0, gt=0.0)
    range_m: Annotated[float, finite_field(0.0, 1000.0)] = Field(50.0, gt=0.0)
    mount_x: Annotated[float, finite_field(-50.0, 50.0)] = 0.0
    mount_y: Annotated[float, finite_field(-50.0, 50.0)] = 0.0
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
    tile: list[Coord] = Field(
        default_factory=list,
        max_length=4,
        description=(
            "xmin, ymin, xmax, ymax of the part of the grid this region owns (region sharding: the grid "
            "is the tile grown by an overlap); empty: the whole grid"
        ),
    )

    @field_validator("tile")
    @classmethod
    def _tile(cls, v: list[float]) -> list[float]:
        if v and (len(v) != 4 or not (v[2] > v[0] and v[3] > v[1])):
            raise ValueError("tile must be empty or xmin, ymin, xmax, ymax with xmax > xmin and ymax > ymin")
        return v

    @field_validator("protocol_version")
    @classmethod
    def _version(cls, v: int) -> int:
        return Header._version(v)


class FusedGrid(Strict):
    """The fused probabilistic occupancy grid: field ``occupancy`` = P(A=1), float32, or
    uint8 when ``grid.encoding.quantization`` is ``probability_u8`` (read it with
    ``cp_schemas.grids.array_from_grid``, which returns the probability either way)."""

    header: RegionHeader
    grid: FoxgloveGrid
    tracking: Literal["reset", "predict"] = "reset"


class UncertaintyMap(Strict):
    """Cells whose occupancy is neither clearly occupied nor clearly free.

    Field ``uncertain`` (uint8: 1 where |p - 0.5| < band). ``band`` is that half-width.
    """

    header: RegionHeader
    grid: FoxgloveGrid
    band: Annotated[float, finite_field(0.0, 0.5)]
    uncertain_fraction: Prob


class Conflict(Strict):
    """Conflicting cells between one agent and one other."""

    other: U32
    cells: Annotated[int, Field(ge=0)]


class AgentReliability(Strict):
    """Reliability indicators for one agent (paper §III-C)."""

    station_id: U32
    age_ms: Annotated[float, finite_field(-1e7, 1e7)] = 0.0
    position_std_m: Annotated[float, finite_field(0.0, 1e6)]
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
    excluded: bool = Field(False, description="screening removed this agent's evidence from the fused grid")
    screen_flags: list[Annotated[str, Field(max_length=32)]] = Field(
        default_factory=list,
        max_length=16,
        description="screening's causes this step (stamp, jump, position, ..., held)",
    )
    summary: Annotated[str, Field(max_length=4096)] = ""


class InputHealth(Strict):
    """What the server received and rejected since start (counts by reason)."""

    received: Annotated[int, Field(ge=0)] = 0
    accepted: Annotated[int, Field(ge=0)] = Field(
        0, description="CPMs that passed validation and admission and were no duplicate"
    )
    rejected: dict[str, int] = Field(default_factory=dict)
    stale: Annotated[int, Field(ge=0)] = 0
    duplicates: Annotated[int, Field(ge=0)] = 0
    out_of_order: Annotated[int, Field(ge=0)] = 0
    superseded: Annotated[int, Field(ge=0)] = Field(
        0,
        description="CPMs left undecoded because a newer CPM of the same station, waiting with "
        "them, was taken instead (a step fuses only each station's newest)",
    )
    evicted: Annotated[int, Field(ge=0)] = Field(0, description="stations whose state was dropped for silence")
    duplicate_source: Annotated[int, Field(ge=0)] = Field(
        0,
        description="CPMs refused because their station's key was heard from two bus sessions within "
        "1 s: neither is fused as that station while both publish",
    )
    duplicate_source_stations: list[U32] = Field(
        default_factory=list, max_length=MAX_AGENTS, description="stations heard from more than one session now"
    )
    dropped: dict[str, int] = Field(
        default_factory=dict,
        description="messages dropped before decoding, by "
        "cause (receive queue full of items or bytes, oversize payload)",
    )
    errors: dict[str, int] = Field(default_factory=dict, description="the server's own failures, by stage:type")
    dropped_senders: dict[str, int] = Field(
        default_factory=dict,
        description="the keys that lost most messages to drops (at most 8: who floods), and every "
        "key of a held station that lost any",
    )
    rejected_held: dict[str, int] = Field(
        default_factory=dict,
        description="of rejected, those on the keys of stations the server held state for (an "
        "admitted station's own CPMs, e.g. delayed past --max-age-ms); the rest came on other keys",
    )
    dropped_held: dict[str, int] = Field(
        default_factory=dict,
        description="of dropped, the CPMs on the keys of stations the server held state for, by "
        "cause; the rest were on other keys (a flood's own losses)",
    )
    agents_alive: list[U32] = Field(default_factory=list, max_length=MAX_AGENTS)
    agents_gone: list[U32] = Field(default_factory=list, max_length=MAX_AGENTS)


CONFIG_EVERY = 50
"""A server's reports between two that carry its configuration (the first one does): 5 s at 10 Hz."""


class ReliabilityReport(Strict):
    header: RegionHeader
    agents: list[AgentReliability] = Field(default_factory=list, max_length=MAX_AGENTS)
    uncertain_fraction: Prob = 0.0
    fov_coverage: Prob = 0.0
    inputs: InputHealth = Field(default_factory=InputHealth)
    timings_ms: dict[str, Annotated[float, finite_field(0.0, 1e7)]] = Field(default_factory=dict)
    config_json: Annotated[str, Field(max_length=16384)] = Field(
        "",
        description="the server's ServerConfig as JSON, so a log says how it was fused: in the server's "
        f"first report and every {CONFIG_EVERY}th after it, empty in the others",
    )


# --- ground truth and clock ----------------------------------------------------------


class VehicleState(Strict):
    """One vehicle's true state (centre reference point)."""

    vehicle_id: Annotated[str, Field(max_length=128)]
    station_id: U32 | None = Field(None, description="set for connected vehicles (absent otherwise)")
    x: Coord
    y: Coord
    yaw: Yaw
    vx: Speed = 0.0
    vy: Speed = 0.0
    length: Size
    width: Size
    connected: bool = False
    real: bool = Field(False, description="mirrored from a real vehicle (hybrid mode)")

    @model_serializer(mode="wrap")
    def _leave_out_unset_station(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # absent, not null: Foxglove's JSON-schema parser has no nullable types
        out: dict[str, Any] = handler(self)
        if out.get("station_id", 0) is None:
            del out["station_id"]
        return out


class Point2(Strict):
    x: Coord
    y: Coord


class Occluder(Strict):
    """A static occluder (building, wall) as a closed polygon in the map frame.

    ``points`` are ``{x, y}`` objects on the wire (Foxglove's JSON-schema parser reads no
    nested arrays); ``[x, y]`` pairs, as older senders and logs have them, are accepted."""

    occluder_id: Annotated[str, Field(max_length=128)]
    points: list[Point2] = Field(min_length=3, max_length=MAX_POLYGON_POINTS)

    @field_validator("points", mode="before")
    @classmethod
    def _pairs(cls, v: object) -> object:
        if isinstance(v, (list, tuple)):
            return [{"x": p[0], "y": p[1]} if isinstance(p, (list, tuple)) and len(p) == 2 else p for p in v]
        return v

    def xy(self) -> list[tuple[float, float]]:
        """The polygon as (x, y) pairs, e.g. for ``np.asarray(o.xy())``."""
        return [(p.x, p.y) for p in self.points]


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
    step_length_s: Annotated[float, finite_field(0.0, 10.0)]
    pace: Literal["lockstep", "realtime"] = "lockstep"
    rt_factor: Annotated[float, finite_field(0.0, 1000.0)] = 1.0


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
