"""Project CPM (map-frame JSON) <-> ETSI CPM V2.1.1 values, field by field (docs/etsi-cpm.md).

Geometry: ETSI positions are offsets (0.01 m) from the reference position, the sending
station's own position in WGS84, along east/north *at that position*; the project's are map
metres. The map frame's WGS84 origin (``cp/<s>/map``) links the two: the reference position
is the ego position projected exactly (``cp_schemas.geodesy``), offsets are taken from the
*quantized* reference position so the only error left on an object is its own 0.005 m rounding.

Values ETSI's CPM does not carry (ego velocity, yaw rate, size, speed std; object velocity
and yaw stds) come back as the project's "not given" (0 or the model default); ego velocity
and yaw rate are then estimated from consecutive reference positions (``EgoMotion``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import TypeAdapter, ValidationError

from .. import models
from ..codec import from_validation_error
from ..geodesy import Origin, enu_basis
from ..mapframe import MapFrame
from . import classes
from . import units as u

CONTAINER_VEHICLE, CONTAINER_RSU, CONTAINER_SENSORS, CONTAINER_REGIONS, CONTAINER_OBJECTS = 1, 2, 3, 4, 5
SENSOR_TYPES = {"other": 0, "radar": 1, "lidar": 2, "camera": 3, "fusion": 12}
_SENSOR_BACK = {
    0: "other",
    1: "radar",
    2: "lidar",
    3: "camera",
    4: "camera",
    5: "camera",
    9: "camera",
    12: "fusion",
    13: "fusion",
}
_UNAVAILABLE_ALT = 800001
Value = dict[str, Any]
"""An asn1tools value of a SEQUENCE (CHOICE values are ``(alternative, value)`` tuples)."""


@dataclass(frozen=True)
class Confidence:
    """One ETSI 95 % confidence type: unit, last valid code, outOfRange and unavailable codes."""

    unit: float
    hi_valid: int
    out_of_range: int
    unavailable: int

    def code(self, std: float) -> int:
        return u.q_confidence(std, self.unit, self.hi_valid, self.out_of_range, self.unavailable)

    def std(self, code: int) -> float:
        return u.v_confidence(code, self.unit, self.out_of_range, self.unavailable)


_POS = Confidence(0.01, 4094, 4095, 4096)  # CoordinateConfidence
_AXIS = Confidence(0.01, 4093, 4094, 4095)  # SemiAxisLength
_ANG = Confidence(math.radians(0.1), 125, 126, 127)  # Wgs84AngleConfidence


@dataclass(frozen=True)
class GeoContext:
    """What a conversion needs besides the CPM: the map origin and the run clock's UTC offset."""

    origin: Origin
    utc_offset_ns: int = 0

    @classmethod
    def from_frame(cls, frame: MapFrame) -> GeoContext:
        o = frame.origin
        return cls(Origin(o.lat, o.lon, o.alt), frame.utc_offset_ns)


@dataclass
class Reference:
    """The quantized reference position and where it sits in the map frame."""

    lat7: int
    lon7: int
    alt_cm: int
    x: float
    y: float

    @property
    def lat(self) -> float:
        return self.lat7 * 1e-7

    @property
    def lon(self) -> float:
        return self.lon7 * 1e-7


def reference_of(ctx: GeoContext, x: float, y: float) -> Reference:
    lat, lon, alt = ctx.origin.to_geodetic(x, y)
    lat7, lon7 = int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7))
    alt_cm = u.q_signed_oor(float(alt), 0.01, -100000, 800000)
    return _place(ctx, lat7, lon7, alt_cm)


def _place(ctx: GeoContext, lat7: int, lon7: int, alt_cm: int) -> Reference:
    alt = None if alt_cm == _UNAVAILABLE_ALT else alt_cm / 100.0
    rx, ry = ctx.origin.to_local(lat7 * 1e-7, lon7 * 1e-7, alt)
    return Reference(lat7, lon7, alt_cm, float(rx), float(ry))


def _local_yaw(ctx: GeoContext, ref: Reference, yaw_map: float) -> float:
    e, n = ctx.origin.vectors_from_map(ref.lat, ref.lon, math.cos(yaw_map), math.sin(yaw_map))
    return math.atan2(float(n), float(e))


def _ellipse(ov: models.OriginatingVehicle) -> Value:
    major_x = ov.x_std >= ov.y_std
    a, b = (ov.x_std, ov.y_std) if major_x else (ov.y_std, ov.x_std)
    if a <= 0.0:
        return {"semiMajorConfidence": 4095, "semiMinorConfidence": 4095, "semiMajorOrientation": 3601}
    return {
        "semiMajorConfidence": _AXIS.code(a),
        "semiMinorConfidence": _AXIS.code(b if b > 0 else a),
        "semiMajorOrientation": 900 if major_x else 0,
    }


def _ellipse_back(e: Value) -> tuple[float, float]:
    a, b = _AXIS.std(e["semiMajorConfidence"]), _AXIS.std(e["semiMinorConfidence"])
    th = math.radians(e["semiMajorOrientation"] / 10.0) if e["semiMajorOrientation"] < 3600 else 0.0
    # major axis at bearing th (clockwise from north): its east share is sin(th)
    sx = math.sqrt((a * math.sin(th)) ** 2 + (b * math.cos(th)) ** 2)
    sy = math.sqrt((a * math.cos(th)) ** 2 + (b * math.sin(th)) ** 2)
    return sx, sy


def management(cpm: models.CPM, ctx: GeoContext, ref: Reference) -> Value:
    ov = cpm.originating_vehicle
    return {
        "referenceTime": u.its_timestamp(cpm.header.generation_time_ns + ctx.utc_offset_ns),
        "referencePosition": {
            "latitude": ref.lat7,
            "longitude": ref.lon7,
            "positionConfidenceEllipse": _ellipse(ov),
            "altitude": {"altitudeValue": ref.alt_cm, "altitudeConfidence": 15},
        },
    }


def vehicle_container(cpm: models.CPM, ctx: GeoContext, ref: Reference) -> Value:
    ov = cpm.originating_vehicle
    heading = (math.pi / 2 - _local_yaw(ctx, ref, ov.yaw)) % (2 * math.pi)  # CW from north
    code = int(round(math.degrees(heading) * 10.0)) % 3600
    return {"orientationAngle": {"value": code, "confidence": _ANG.code(ov.yaw_std)}}


def sensor_container(sensors: list[models.SensorInfo]) -> list[Value]:
    out = []
    for s in sensors:
        ref_point = {
            "xCoordinate": u.q_int(s.mount_x, 0.01, -32767, 32766, "sensors mount_x"),
            "yCoordinate": u.q_int(s.mount_y, 0.01, -32767, 32766, "sensors mount_y"),
        }
        rng = u.q_int(s.range_m, 0.1, 0, 4095, "sensors range_m")
        if s.fov_deg >= 360.0 - 0.05:
            shape = ("circular", {"shapeReferencePoint": ref_point, "radius": rng})
        else:
            half = math.radians(s.fov_deg) / 2.0
            shape = (
                "radial",
                {
                    "shapeReferencePoint": ref_point,
                    "range": rng,
                    "horizontalOpeningAngleStart": u.q_angle(s.mount_yaw - half),
                    "horizontalOpeningAngleEnd": u.q_angle(s.mount_yaw + half),
                },
            )
        out.append(
            {
                "sensorId": s.sensor_id,
                "sensorType": SENSOR_TYPES[s.sensor_type],
                "perceptionRegionShape": shape,
                "shadowingApplies": True,
            }
        )
    return out


_FORMS = {c: classes.to_etsi(c) for c in models.ObjectClass}


def _codes(std: np.ndarray, c: Confidence) -> np.ndarray:
    """``Confidence.code`` for an array of stds (the same arithmetic, element by element)."""
    v = np.ceil(u.Z95 * std / c.unit - 1e-9)
    v = np.where(v <= c.hi_valid, np.maximum(1.0, v), c.out_of_range)
    return np.where(std <= 0.0, c.unavailable, v).astype(int)


def _dimension_codes(m: np.ndarray) -> np.ndarray:
    """``units.q_dimension`` for an array (round half to even, as Python's ``round``)."""
    v = np.rint(m * 10.0)
    return np.where(v >= 255, 255, np.maximum(1.0, v)).astype(int)


def object_columns(
    objects: list[models.PerceivedObject], ctx: GeoContext, ref: Reference
) -> tuple[dict[str, np.ndarray], list[int]]:
    """ETSI integer columns (``columns.FIELDS``) and classes of map-frame objects, all at once."""
    k = len(objects)
    a = np.array(
        [(o.x - ref.x, o.y - ref.y, o.vx, o.vy, o.yaw, o.x_std, o.y_std, o.length, o.width) for o in objects],
        dtype=float,
    ).reshape(k, 9)
    (f00, f01), (f10, f11) = _from_map_matrix(ctx, ref)
    x, y = np.concatenate([a[:, 0], a[:, 2], np.cos(a[:, 4])]), np.concatenate([a[:, 1], a[:, 3], np.sin(a[:, 4])])
    east, north = f00 * x + f01 * y, f10 * x + f11 * y
    pos = np.clip(np.rint(np.stack([east[:k], north[:k]]) * 100.0), -131072, 131071).astype(int)
    vel = np.clip(np.rint(np.stack([east[k : 2 * k], north[k : 2 * k]]) * 100.0), -16383, 16382).astype(int)
    same = np.full(k, 127)
    cols = {
        "object_id": np.array([o.object_id for o in objects], dtype=int),
        "mdt": np.array([o.measurement_age_ms for o in objects], dtype=int),
        "px": pos[0],
        "pxc": _codes(a[:, 5], _POS),
        "py": pos[1],
        "pyc": _codes(a[:, 6], _POS),
        "ve": vel[0],
        "vec": same,
        "vn": vel[1],
        "vnc": same,
        "z": (np.rint(np.degrees(np.arctan2(north[2 * k :], east[2 * k :])) * 10.0).astype(int)) % 3600,
        "zc": same,
        "w": _dimension_codes(a[:, 8]),
        "wc": np.full(k, 32),
        "ln": _dimension_codes(a[:, 7]),
        "lnc": np.full(k, 32),
        "q": np.rint(np.array([o.existence_confidence for o in objects], dtype=float) * 15).astype(int),
    }
    return cols, [int(o.classification) for o in objects]


def perceived_objects(objects: list[models.PerceivedObject], ctx: GeoContext, ref: Reference) -> list[Value]:
    """ETSI ``PerceivedObject`` values (asn1tools dicts) for map-frame objects."""
    if not objects:
        return []
    cols, kinds = object_columns(objects, ctx, ref)
    c = {name: v.tolist() for name, v in cols.items()}
    rows = zip(
        c["object_id"], c["mdt"], c["px"], c["pxc"], c["py"], c["pyc"], c["ve"], c["vn"], c["z"], c["w"], c["ln"],
        c["q"], kinds, strict=True,
    )  # fmt: skip
    return [
        {
            "objectId": oid,
            "measurementDeltaTime": mdt,
            "position": {"xCoordinate": {"value": x, "confidence": xc}, "yCoordinate": {"value": y, "confidence": yc}},
            "velocity": (
                "cartesianVelocity",
                {"xVelocity": {"value": ve, "confidence": 127}, "yVelocity": {"value": vn, "confidence": 127}},
            ),
            "angles": {"zAngle": {"value": z, "confidence": 127}},
            "objectDimensionY": {"value": w, "confidence": 32},
            "objectDimensionX": {"value": ln, "confidence": 32},
            "objectPerceptionQuality": q,
            "classification": [{"objectClass": _FORMS[kind], "confidence": 101}],
        }
        for oid, mdt, x, xc, y, yc, ve, vn, z, w, ln, q, kind in rows
    ]


def object_container(objects: list[Value], total: int) -> Value:
    return {"numberOfPerceivedObjects": min(255, total), "perceivedObjects": objects}


# --- ETSI -> project ------------------------------------------------------------------------


class Dropped(ValueError):
    """An object or message the standard's special values make unusable (counted by reason)."""

    def __init__(self, reason: str, detail: str, field: str = "") -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.field = field


def reference_back(ctx: GeoContext, mgmt: Value) -> Reference:
    rp = mgmt["referencePosition"]
    if rp["latitude"] == 900000001 or rp["longitude"] == 1800000001:
        raise Dropped(
            "reference_unavailable", "latitude/longitude unavailable", "managementContainer.referencePosition"
        )
    return _place(ctx, rp["latitude"], rp["longitude"], rp["altitude"]["altitudeValue"])


def ego_back(ctx: GeoContext, mgmt: Value, vehicle: Value | None, ref: Reference) -> Value:
    sx, sy = _ellipse_back(mgmt["referencePosition"]["positionConfidenceEllipse"])
    yaw, yaw_std = 0.0, 0.0
    if vehicle is not None:
        a = vehicle["orientationAngle"]
        if a["value"] < 3600:
            yaw = ctx.origin.yaw_to_map(ref.lat, ref.lon, math.pi / 2 - math.radians(a["value"] / 10.0))
        yaw_std = _ANG.std(a["confidence"])
    return dict(x=ref.x, y=ref.y, yaw=yaw, x_std=sx, y_std=sy, yaw_std=min(yaw_std, models.ANGLE))


def sensors_back(items: list[Value]) -> list[models.SensorInfo]:
    out = []
    for s in items:
        kind, shape = s.get("perceptionRegionShape", (None, None))
        if kind not in ("radial", "circular"):
            continue  # other shapes (polygons, ellipses) have no FoV/range form in the project
        rp = shape.get("shapeReferencePoint", {"xCoordinate": 0, "yCoordinate": 0})
        common = dict(
            sensor_id=s["sensorId"],
            sensor_type=_SENSOR_BACK.get(s["sensorType"], "other"),
            mount_x=rp["xCoordinate"] / 100.0,
            mount_y=rp["yCoordinate"] / 100.0,
        )
        if kind == "circular":
            rng = shape["radius"] / 10.0
            if rng > 0:
                out.append(models.SensorInfo(fov_deg=360.0, range_m=rng, **common))
            continue
        a0, a1 = shape["horizontalOpeningAngleStart"], shape["horizontalOpeningAngleEnd"]
        width = (a1 - a0) % 3600 or 3600
        rng = shape["range"] / 10.0
        if rng > 0 and a0 < 3600 and a1 < 3600:
            yaw = math.radians(((a0 + width / 2.0) % 3600) / 10.0)
            out.append(
                models.SensorInfo(
                    fov_deg=width / 10.0, range_m=rng, mount_yaw=yaw - 2 * math.pi if yaw > math.pi else yaw, **common
                )
            )
    return out


def _class_back(p: Value, vehicle_set: frozenset[int] | None) -> models.ObjectClass:
    """The most confident classification entry the table knows (101 = unavailable ranks last)."""
    entries = p.get("classification", [])
    for entry in entries if len(entries) < 2 else sorted(entries, key=lambda c: -(c["confidence"] % 101)):
        got = classes.from_etsi(entry["objectClass"], vehicle_set)
        if got is not None:
            return got
    return models.ObjectClass.UNKNOWN


def _velocity_local(p: Value) -> tuple[float, float]:
    kind, vel = p.get("velocity", (None, None))
    if kind == "cartesianVelocity":
        ve, vn = vel["xVelocity"]["value"], vel["yVelocity"]["value"]
        if 16383 not in (ve, vn):
            return ve / 100.0, vn / 100.0
    elif (
        kind == "polarVelocity"
        and vel["velocityMagnitude"]["speedValue"] < 16382
        and vel["velocityDirection"]["value"] < 3600
    ):
        s, d = vel["velocityMagnitude"]["speedValue"] / 100.0, math.radians(vel["velocityDirection"]["value"] / 10.0)
        return s * math.cos(d), s * math.sin(d)
    return 0.0, 0.0


_NO_DIMENSION = {"value": 256}
_NO_ANGLE = {"zAngle": {"value": 3601}}
_OBJECTS = TypeAdapter(list[models.PerceivedObject])


def _stds(codes: np.ndarray, c: Confidence) -> np.ndarray:
    """``Confidence.std`` for an array of codes (the same arithmetic, element by element)."""
    return np.where(
        codes == c.unavailable,
        0.0,
        np.where(codes == c.out_of_range, c.out_of_range * c.unit / u.Z95, codes * c.unit / u.Z95),
    )


def _gather(raw: list[Value]) -> tuple[list[Value], list[tuple[float, ...]], dict[str, int]]:
    """The objects that have a position, the numbers ``objects_back`` converts, and the dropped."""
    dropped: dict[str, int] = {}
    keep: list[Value] = []
    rows: list[tuple[float, ...]] = []
    for p in raw:
        pos = p["position"]
        xc, yc = pos["xCoordinate"], pos["yCoordinate"]
        if xc["value"] in (-131072, 131071) or yc["value"] in (-131072, 131071):
            dropped["position_out_of_range"] = dropped.get("position_out_of_range", 0) + 1
            continue
        keep.append(p)
        rows.append(
            (
                xc["value"] / 100.0,
                yc["value"] / 100.0,
                *_velocity_local(p),
                p.get("angles", _NO_ANGLE)["zAngle"]["value"],
                xc["confidence"],
                yc["confidence"],
                p.get("objectDimensionX", _NO_DIMENSION)["value"],
                p.get("objectDimensionY", _NO_DIMENSION)["value"],
                p.get("objectPerceptionQuality", 15) / 15.0,
            )
        )
    return keep, rows, dropped


def objects_back(
    raw: list[Value], ctx: GeoContext, ref: Reference, vehicle_set: frozenset[int] | None
) -> tuple[list[models.PerceivedObject], dict[str, int]]:
    """Project objects for ETSI ``PerceivedObject`` values, and the ones dropped by reason."""
    keep, rows, dropped = _gather(raw)
    if not keep:
        return [], dropped
    kinds: list[models.ObjectClass | str] = []
    for p in keep:
        try:
            kinds.append(_class_back(p, vehicle_set))
        except ValueError as e:
            kinds.append("value_set" if "value set" in str(e) else "out_of_contract:classification")
    ids = [p.get("objectId", 0) for p in keep]
    return objects_from_rows(
        np.array(rows, dtype=float), ids, [p["measurementDeltaTime"] for p in keep], kinds, ctx, ref, dropped
    )


def _from_map_matrix(ctx: GeoContext, ref: Reference) -> tuple[tuple[float, float], tuple[float, float]]:
    """``Origin.vectors_from_map`` at the reference position as a 2x2 matrix (it is linear)."""
    f = ctx.origin._R[:2] @ enu_basis(ref.lat, ref.lon)[:2].T  # rows: map x, y in local east/north
    return (float(f[0, 0]), float(f[1, 0])), (float(f[0, 1]), float(f[1, 1]))


def _to_map_matrix(ctx: GeoContext, ref: Reference) -> tuple[tuple[float, float], tuple[float, float]]:
    """``Origin.vectors_to_map`` at the reference position as a 2x2 matrix (it is linear)."""
    b = enu_basis(ref.lat, ref.lon)[:2] @ ctx.origin._R.T  # rows: local east, north in the map frame
    return (float(b[0, 0]), float(b[1, 0])), (float(b[0, 1]), float(b[1, 1]))


def objects_from_rows(
    a: np.ndarray,
    ids: list[int],
    mdts: list[int],
    kinds: list[models.ObjectClass | str],
    ctx: GeoContext,
    ref: Reference,
    dropped: dict[str, int],
) -> tuple[list[models.PerceivedObject], dict[str, int]]:
    """Map-frame objects for ``_gather``'s number rows (a class, or the reason it has none)."""
    k = len(a)
    known = a[:, 4] < 3600
    zl = np.radians(np.where(known, a[:, 4], 0.0) / 10.0)
    # the local east/north -> map rotation at the reference position (linear: one 2x2 matrix)
    (m00, m01), (m10, m11) = _to_map_matrix(ctx, ref)
    e, n = np.stack([a[:, 0], a[:, 2], np.cos(zl)]), np.stack([a[:, 1], a[:, 3], np.sin(zl)])
    mx, my = m00 * e + m01 * n, m10 * e + m11 * n
    num = np.empty((k, 10))
    num[:, 0], num[:, 1], num[:, 2], num[:, 3] = ref.x + mx[0], ref.y + my[0], mx[1], my[1]
    num[:, 4] = np.where(known, np.arctan2(my[2], mx[2]), 0.0)
    default = models.PerceivedObject.model_fields
    num[:, 5] = np.where(a[:, 7] == 256, default["length"].default, a[:, 7] / 10.0)
    num[:, 6] = np.where(a[:, 8] == 256, default["width"].default, a[:, 8] / 10.0)
    num[:, 7:9] = _stds(a[:, 5:7], _POS)
    num[:, 9] = a[:, 9]
    items = []
    rows = zip(ids, mdts, kinds, num.tolist(), strict=True)
    for oid, mdt, cls, (x, y, vx, vy, yaw, length, width, sx, sy, q) in rows:
        if isinstance(cls, str):
            dropped[cls] = dropped.get(cls, 0) + 1
            continue
        items.append(
            {
                "object_id": oid,
                "x": x,
                "y": y,
                "vx": vx,
                "vy": vy,
                "yaw": yaw,
                "length": length,
                "width": width,
                "x_std": sx,
                "y_std": sy,
                "existence_confidence": q,
                "classification": cls,
                "measurement_age_ms": mdt,
            }
        )
    try:
        return _OBJECTS.validate_python(items), dropped  # all at once; one by one only if some are bad
    except ValueError:
        pass
    out = []
    for item in items:
        try:
            out.append(models.PerceivedObject(**item))
        except ValidationError as e:  # counted by the project's reason and the object's field
            rej = from_validation_error(e)
            label = f"{rej.reason}:objects.{rej.field}"
            dropped[label] = dropped.get(label, 0) + 1
    return out, dropped
