"""The real-vehicle record, format version 1: one JSON object per message.

A real vehicle's stack sends one record per perception cycle (NDJSON line on stdin or TCP,
one UDP datagram, or ``RealVehicleAdapter.publish``)::

    {"v": 1, "stamp": "2026-12-13T10:00:00.100Z", "frame": "wgs84",
     "ego": {"lat": 48.137154, "lon": 11.576124, "heading_deg": 87.5, "speed": 8.1,
             "yaw_rate": 0.02, "pos_std": 0.05, "yaw_std": 0.01, "length": 4.6, "width": 1.9},
     "objects": [{"id": 3, "lat": 48.13722, "lon": 11.57650, "speed": 5.0, "heading_deg": 270,
                  "length": 4.5, "width": 1.8, "confidence": 0.9, "class": "vehicle"}]}

Fields (SI units; anything else is rejected with a message that names the likely mistake):

* ``v`` — format version, must be 1.
* ``stamp`` — measurement time in UTC: integer nanoseconds since the Unix epoch, or an
  ISO-8601 string with a zone (``Z`` or ``+hh:mm``), up to 9 fractional digits.
* ``frame`` — ``"wgs84"`` (lat/lon degrees, converted with the adapter's ``--origin``) or
  ``"local"`` (x/y metres in the map frame: ENU, x east, y north, from the same origin).
* ``ego`` — position (``lat``/``lon`` [``alt``] or ``x``/``y``); orientation ``yaw`` (rad,
  CCW from east) or, in wgs84, ``heading_deg`` (compass: 0 = north, clockwise); velocity
  ``speed`` (m/s along the heading) or ``vx``/``vy`` (m/s east/north); ``yaw_rate`` (rad/s,
  CCW); one-sigma ``pos_std`` (or ``x_std``/``y_std``, m), ``yaw_std`` (rad), ``speed_std``
  (m/s); ``length``/``width`` (m).
* ``objects`` (≤ 255) — ``id`` (0..65535, stable per track), position as for ego, ``yaw`` or
  ``heading_deg``, ``speed`` or ``vx``/``vy``, ``length``/``width``, ``x_std``/``y_std``,
  ``confidence`` (0..1), ``class`` (vehicle | car | truck | bus | motorcycle | person |
  pedestrian | cyclist | bicycle | animal | other | unknown, or the ObjectClass number),
  ``age_ms`` (measurement time − stamp, −2048..2047).
* ``sensors`` (optional) — ``[{"fov_deg": 120, "range_m": 80, "mount_x": 1.5, ...}]``
  (cp_schemas.models.SensorInfo fields); default: the adapter's ``--sensor-fov-deg/-range-m``.

Unknown fields are rejected (a typo would otherwise silently drop data).
"""

from __future__ import annotations

import math
import re
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError

from cp_schemas import codec, models

RECORD_VERSION = 1
MAX_SPEED = 70.0  # m/s (252 km/h): beyond this a value is almost surely km/h
MAX_YAW_RATE = 2.5  # rad/s (143 deg/s): beyond this, deg/s
MAX_LOCAL = 100_000.0  # m: further is a projected (UTM) or ECEF coordinate, not local
MAX_LENGTH = 30.0
MAX_WIDTH = 5.0
TWO_PI = 2.0 * math.pi + 1e-9

C = models.ObjectClass
CLASS_NAMES = {
    "unknown": C.UNKNOWN,
    "vehicle": C.PASSENGER_CAR,
    "car": C.PASSENGER_CAR,
    "truck": C.HEAVY_TRUCK,
    "bus": C.BUS,
    "van": C.LIGHT_TRUCK,
    "trailer": C.TRAILER,
    "tram": C.TRAM,
    "moped": C.MOPED,
    "motorcycle": C.MOTORCYCLE,
    "person": C.PEDESTRIAN,
    "pedestrian": C.PEDESTRIAN,
    "cyclist": C.CYCLIST,
    "bicycle": C.CYCLIST,
    "scooter": C.LIGHT_VRU_VEHICLE,
    "animal": C.ANIMAL,
    "other": C.OTHER_SINGLE_OBJECT,
}
"""Names a record may use for ``class``; numbers are ``ObjectClass`` (= ETSI's) numbers."""


def _err(kind: str, msg: str) -> PydanticCustomError:
    return PydanticCustomError(kind, msg)


Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True)


class _Pose(_Strict):
    lat: Finite | None = None
    lon: Finite | None = None
    alt: Finite | None = Field(None, description="m above the ellipsoid; default: the origin's")
    x: Finite | None = None
    y: Finite | None = None
    yaw: Finite | None = Field(None, description="rad, CCW from east")
    heading_deg: Finite | None = Field(None, description="compass degrees: 0 = north, clockwise")
    speed: Finite | None = Field(None, description="m/s along the heading")
    vx: Finite | None = Field(None, description="m/s east")
    vy: Finite | None = Field(None, description="m/s north")
    length: Finite = 4.5
    width: Finite = 1.8
    x_std: Finite | None = None
    y_std: Finite | None = None

    @field_validator("lat")
    @classmethod
    def _lat(cls, v):
        if v is not None and not -90.0 <= v <= 90.0:
            raise _err(
                "wrong_units",
                f"lat {v} is outside [-90, 90]: lat/lon are decimal degrees "
                "(not NMEA ddmm.mmmm, not 1e-7 integers, not metres)",
            )
        return v

    @field_validator("lon")
    @classmethod
    def _lon(cls, v):
        if v is not None and not -180.0 <= v <= 180.0:
            raise _err(
                "wrong_units",
                f"lon {v} is outside [-180, 180]: lat/lon are decimal degrees "
                "(not NMEA dddmm.mmmm, not 1e-7 integers, not metres)",
            )
        return v

    @field_validator("x", "y")
    @classmethod
    def _xy(cls, v):
        if v is not None and abs(v) > MAX_LOCAL:
            raise _err(
                "wrong_units",
                f"local coordinate {v} m is more than {MAX_LOCAL:.0f} m from the origin: "
                "a projected (UTM) or ECEF coordinate? local x/y are metres east/north "
                "of --origin; send lat/lon with frame 'wgs84' instead",
            )
        return v

    @field_validator("yaw")
    @classmethod
    def _yaw(cls, v):
        if v is not None and abs(v) > TWO_PI:
            raise _err(
                "wrong_units",
                f"yaw {v} is beyond 2π: degrees? yaw is radians CCW from east "
                "(send a compass heading in degrees as heading_deg)",
            )
        return v

    @field_validator("heading_deg")
    @classmethod
    def _heading(cls, v):
        if v is not None and not -360.0 <= v <= 360.0:
            raise _err("wrong_units", f"heading_deg {v} is outside [-360, 360]")
        return v

    @field_validator("speed", "vx", "vy")
    @classmethod
    def _speed(cls, v, info):
        if v is not None and abs(v) > MAX_SPEED:
            raise _err(
                "wrong_units",
                f"{info.field_name} {v} m/s is implausible ({v * 3.6:.0f} km/h): km/h? {info.field_name} is m/s",
            )
        return v

    @field_validator("length", "width")
    @classmethod
    def _size(cls, v, info):
        lim = MAX_LENGTH if info.field_name == "length" else MAX_WIDTH
        if not 0.0 < v <= lim:
            raise _err(
                "wrong_units", f"{info.field_name} {v} m is not in (0, {lim:g}] m: centimetres? sizes are metres"
            )
        return v

    @field_validator("x_std", "y_std")
    @classmethod
    def _std(cls, v, info):
        return _check_std(v, info.field_name)

    def _check_frame(self, frame: str, what: str, need_yaw: bool) -> None:
        local = {k for k in ("x", "y") if getattr(self, k) is not None}
        geo = {k for k in ("lat", "lon", "alt", "heading_deg") if getattr(self, k) is not None}
        if frame == "wgs84":
            if local:
                raise _err(
                    "wrong_frame",
                    f"frame is 'wgs84' but {what} has local {'/'.join(sorted(local))}: "
                    "send lat/lon, or declare frame 'local'",
                )
            if self.lat is None or self.lon is None:
                raise _err("missing_field", f"frame is 'wgs84': {what} needs lat and lon (decimal degrees)")
        else:
            if geo:
                raise _err(
                    "wrong_frame",
                    f"frame is 'local' but {what} has {'/'.join(sorted(geo))}: "
                    "send x/y/yaw in metres/radians, or declare frame 'wgs84'",
                )
            if self.x is None or self.y is None:
                raise _err("missing_field", f"frame is 'local': {what} needs x and y (metres)")
        if self.yaw is not None and self.heading_deg is not None:
            raise _err("ambiguous", f"{what} has both yaw and heading_deg: send one")
        if need_yaw and self.yaw is None and self.heading_deg is None:
            raise _err("missing_field", f"{what} needs yaw (rad){' or heading_deg' if frame == 'wgs84' else ''}")
        if self.speed is not None and (self.vx is not None or self.vy is not None):
            raise _err("ambiguous", f"{what} has both speed and vx/vy: send one")
        if (self.vx is None) != (self.vy is None):
            raise _err("missing_field", f"{what}: vx and vy go together")


def _check_std(v, name: str):
    """A one-sigma value: absent, or in [0, 1000] (m or m/s)."""
    if v is not None and not 0.0 <= v <= 1000.0:
        raise _err("out_of_range", f"{name} {v} must be in [0, 1000]")
    return v


class EgoRecord(_Pose):
    """The vehicle's own state (reference point: footprint centre)."""

    yaw_rate: Finite = Field(0.0, description="rad/s, CCW")
    pos_std: Finite | None = Field(None, description="m, one-sigma horizontal; sets x_std and y_std")
    yaw_std: Finite = 0.0
    speed_std: Finite = 0.0

    @field_validator("yaw_rate")
    @classmethod
    def _yaw_rate(cls, v):
        if abs(v) > MAX_YAW_RATE:
            raise _err("wrong_units", f"yaw_rate {v} rad/s is implausible for a road vehicle: deg/s? yaw_rate is rad/s")
        return v

    @field_validator("pos_std", "speed_std")
    @classmethod
    def _std2(cls, v, info):
        return _check_std(v, info.field_name)

    @field_validator("yaw_std")
    @classmethod
    def _yaw_std(cls, v):
        if not 0.0 <= v <= TWO_PI:
            raise _err("wrong_units", f"yaw_std {v} is not in [0, 2π]: degrees? yaw_std is radians")
        return v


class ObjectRecord(_Pose):
    """One perceived object, in the record's frame."""

    id: Annotated[int, Field(ge=0, le=65535)]
    confidence: Finite = 1.0
    class_: str | int = Field("vehicle", alias="class")
    age_ms: Annotated[int, Field(ge=-2048, le=2047)] = 0

    @field_validator("confidence")
    @classmethod
    def _conf(cls, v):
        if not 0.0 <= v <= 1.0:
            raise _err(
                "wrong_units", f"confidence {v} is not in [0, 1]{': percent? send 0..1' if 1 < v <= 100 else ''}"
            )
        return v

    @field_validator("class_")
    @classmethod
    def _class(cls, v):
        if isinstance(v, int):
            try:
                models.ObjectClass(v)
            except ValueError:
                raise _err(
                    "bad_enum",
                    f"class {v} is not an ObjectClass number "
                    f"({', '.join(f'{c.value}={c.name.lower()}' for c in models.ObjectClass)})",
                ) from None
        elif v.lower() not in CLASS_NAMES:
            raise _err("bad_enum", f"class {v!r} unknown; use one of {', '.join(CLASS_NAMES)}")
        return v

    @property
    def object_class(self) -> models.ObjectClass:
        v = self.class_
        return models.ObjectClass(v) if isinstance(v, int) else CLASS_NAMES[v.lower()]


_ISO = re.compile(r"^(\d{4}-\d{2}-\d{2})[T ](\d{2}:\d{2}:\d{2})(?:\.(\d{1,9}))?(Z|[+-]\d{2}:?\d{2})?$")


def parse_stamp(v: Any) -> int:
    """UTC stamp -> integer ns since the epoch; ValueError (with the likely mistake) otherwise."""
    if isinstance(v, bool):
        raise _err("wrong_type", "stamp must be integer ns or an ISO-8601 UTC string")
    if isinstance(v, float):
        raise _err(
            "wrong_units",
            f"stamp {v!r} is a float: send integer nanoseconds since the epoch "
            "(float seconds lose precision) or an ISO-8601 UTC string",
        )
    if isinstance(v, int):
        if v >= 10**18 and v < 4 * 10**18:
            return v
        unit = (
            "seconds"
            if abs(v) < 10**11
            else "milliseconds"
            if abs(v) < 10**14
            else "microseconds"
            if abs(v) < 10**17
            else None
        )
        hint = f" looks like {unit} since the epoch" if unit else " is not a plausible time"
        raise _err("wrong_units", f"stamp {v}{hint}: stamp wants integer NANOseconds since the Unix epoch (UTC)")
    if isinstance(v, str):
        m = _ISO.match(v.strip())
        if not m:
            raise _err("bad_stamp", f"stamp {v!r} is not ISO-8601 like 2026-12-13T10:00:00.123456789Z")
        day, tod, frac, zone = m.groups()
        if zone is None:
            raise _err("bad_stamp", f"stamp {v!r} has no time zone: add 'Z' for UTC")
        z = "+00:00" if zone == "Z" else (zone if ":" in zone else zone[:3] + ":" + zone[3:])
        try:
            dt = datetime.fromisoformat(f"{day}T{tod}{z}")
        except ValueError as e:
            raise _err("bad_stamp", f"stamp {v!r}: {e}") from None
        ns = int(dt.astimezone(UTC).timestamp()) * 10**9 + int((frac or "0").ljust(9, "0"))
        return parse_stamp(ns)
    raise _err("wrong_type", "stamp must be integer ns or an ISO-8601 UTC string")


class RealRecord(_Strict):
    """One real-vehicle record, format version 1 (see the module docstring)."""

    v: int = Field(description="record format version, must be 1")
    stamp: int | str | float = Field(description="UTC: integer ns since the epoch or ISO-8601 with zone")
    frame: Literal["wgs84", "local"]
    ego: EgoRecord
    objects: list[ObjectRecord] = Field(default_factory=list, max_length=models.MAX_OBJECTS)
    sensors: list[models.SensorInfo] | None = Field(None, max_length=models.MAX_SENSORS)

    @field_validator("v")
    @classmethod
    def _v(cls, v):
        if v != RECORD_VERSION:
            raise _err("wrong_version", f"record v={v}; this adapter reads v={RECORD_VERSION}")
        return v

    @field_validator("stamp")
    @classmethod
    def _stamp(cls, v):
        return parse_stamp(v)

    @model_validator(mode="after")
    def _frames(self) -> RealRecord:
        self.ego._check_frame(self.frame, "ego", need_yaw=True)
        for i, o in enumerate(self.objects):
            try:
                o._check_frame(self.frame, f"objects.{i}", need_yaw=False)
            except PydanticCustomError as e:
                raise _err(e.type, str(e)) from None
        ids = [o.id for o in self.objects]
        if len(set(ids)) != len(ids):
            raise _err("duplicate_id", "objects: two objects share an id")
        return self

    @property
    def stamp_ns(self) -> int:
        return int(self.stamp)  # normalised by the validator


def validate_record(data: bytes | str | dict | RealRecord) -> RealRecord:
    """Parse and check one record; raises ``codec.Rejected`` (reason, field, message)."""
    if isinstance(data, RealRecord):
        return data
    try:
        if isinstance(data, dict):
            return RealRecord.model_validate(data)
        rec = RealRecord.model_validate_json(data)
        codec.reject_duplicate_keys(data.encode() if isinstance(data, str) else bytes(data))
        return rec
    except ValidationError as err:
        e = err.errors(include_url=False)[0]
        typ = e.get("type", "invalid")
        loc = ".".join(str(p) for p in e.get("loc", ()))
        msg = e.get("msg", "")
        custom = {
            "wrong_units",
            "wrong_frame",
            "missing_field",
            "ambiguous",
            "bad_enum",
            "bad_stamp",
            "wrong_version",
            "wrong_type",
            "duplicate_id",
            "out_of_range",
        }
        if typ in custom:
            reason = typ
        else:
            reason = codec._ERROR_REASON.get(typ, "invalid")
            if typ == "json_invalid":
                reason = "truncated_json" if "EOF" in msg else "malformed_json"
        if reason == "unknown_field" and loc.split(".")[-1] in ("x", "y", "lat", "lon"):
            reason = "wrong_frame"
        return _raise(reason, loc, msg)
    except (ValueError, UnicodeDecodeError, RecursionError) as err:
        _raise("malformed_json", "", str(err)[:200])
    raise AssertionError("unreachable")


def _raise(reason: str, loc: str, msg: str):
    msg = msg.removeprefix("Value error, ")
    raise codec.Rejected(reason, loc, msg[:300])
