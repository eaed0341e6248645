"""A validated real-vehicle record into the map frame: the ``AgentView`` it publishes, and back.

``record.py`` says what a record may hold; this module turns a checked record (WGS84 or local)
into map-frame poses and a ``source = REAL`` ``AgentView``, and builds a local-frame record from
wire models for the Python API. It relies on the checks ``RealRecord`` has made (a frame's
fields present, vx/vy together), so it does not repeat them.
"""

from __future__ import annotations

import math

from cp_schemas import codec, models

from .geo import Origin
from .record import RECORD_VERSION, EgoRecord, ObjectRecord, RealRecord


def _wrap(a: float) -> float:
    w = (a + math.pi) % (2.0 * math.pi) - math.pi
    return math.pi if w == -math.pi else w


def _pose_to_local(
    p: EgoRecord | ObjectRecord, frame: str, origin: Origin | None, default_yaw: float | None = None
) -> tuple[float, float, float, float, float]:
    """(x, y, yaw, vx, vy) in the map frame (of a pose ``RealRecord`` has checked with ``_check_frame``)."""
    yaw: float | None
    vx: float | None
    vy: float | None
    if frame == "wgs84":
        if origin is None:
            raise codec.Rejected("no_origin", "", "record is in frame 'wgs84' but no --origin LAT,LON is configured")
        assert p.lat is not None and p.lon is not None  # _check_frame: wgs84 needs lat and lon
        x, y = origin.to_local(p.lat, p.lon, p.alt)
        if p.heading_deg is not None:
            yaw = origin.yaw_from_heading(p.lat, p.lon, p.heading_deg)
        elif p.yaw is not None:
            yaw = origin.yaw_to_map(p.lat, p.lon, p.yaw)
        else:
            yaw = None
        if p.vx is not None:
            assert p.vy is not None  # _check_frame: vx and vy go together
            vx, vy = origin.rotate_from(p.lat, p.lon, p.vx, p.vy)
        else:
            vx = vy = None
    else:
        assert p.x is not None and p.y is not None  # _check_frame: local needs x and y
        x, y, yaw = float(p.x), float(p.y), p.yaw
        vx, vy = p.vx, p.vy
    if yaw is None:
        if vx is not None and vy is not None and math.hypot(vx, vy) > 0.5:
            yaw = math.atan2(vy, vx)
        else:
            yaw = default_yaw if default_yaw is not None else 0.0
    if vx is None or vy is None:  # (both or neither: _check_frame)
        s = p.speed or 0.0
        vx, vy = s * math.cos(yaw), s * math.sin(yaw)
    return x, y, _wrap(yaw), float(vx), float(vy)


def _objects_wgs84(objs: list[ObjectRecord], origin: Origin | None) -> list[tuple[float, float, float, float, float]]:
    """``_pose_to_local`` for many wgs84 objects at once (same results, whole-array numpy)."""
    if origin is None:
        raise codec.Rejected("no_origin", "", "record is in frame 'wgs84' but no --origin LAT,LON is configured")
    import numpy as np

    lat = np.array([o.lat for o in objs], float)
    lon = np.array([o.lon for o in objs], float)
    alt = np.array([origin.alt if o.alt is None else o.alt for o in objs], float)
    x, y = origin.to_local(lat, lon, alt)
    x, y = np.atleast_1d(x), np.atleast_1d(y)
    h = np.array([math.radians(o.heading_deg) if o.heading_deg is not None else np.nan for o in objs])
    yl = np.array([o.yaw if o.yaw is not None else np.nan for o in objs])
    de = np.where(np.isfinite(h), np.sin(h), np.cos(yl))
    dn = np.where(np.isfinite(h), np.cos(h), np.sin(yl))
    hx, hy = origin.vectors_to_map(lat, lon, np.nan_to_num(de), np.nan_to_num(dn))
    has_yaw = np.isfinite(h) | np.isfinite(yl)
    vxl = np.array([o.vx if o.vx is not None else 0.0 for o in objs])
    vyl = np.array([o.vy if o.vy is not None else 0.0 for o in objs])
    mvx, mvy = origin.vectors_to_map(lat, lon, vxl, vyl)
    out = []
    for i, o in enumerate(objs):
        if has_yaw[i]:
            yaw = math.atan2(hy[i], hx[i])
        elif o.vx is not None and math.hypot(mvx[i], mvy[i]) > 0.5:
            yaw = math.atan2(mvy[i], mvx[i])
        else:
            yaw = 0.0
        if o.vx is not None:
            vx, vy = float(mvx[i]), float(mvy[i])
        else:
            sp = o.speed or 0.0
            vx, vy = sp * math.cos(yaw), sp * math.sin(yaw)
        out.append((float(x[i]), float(y[i]), _wrap(yaw), vx, vy))
    return out


def record_to_view(
    rec: RealRecord, station_id: int, origin: Origin | None, sensors: list[models.SensorInfo] | None = None
) -> models.AgentView:
    """The record as an AgentView in the local map frame (source = REAL, time = the record stamp)."""
    e = rec.ego
    x, y, yaw, vx, vy = _pose_to_local(e, rec.frame, origin)
    xs = e.x_std if e.x_std is not None else (e.pos_std or 0.0)
    ys = e.y_std if e.y_std is not None else (e.pos_std or 0.0)
    ego = models.OriginatingVehicle(
        x=x,
        y=y,
        vx=vx,
        vy=vy,
        yaw=yaw,
        yaw_rate=e.yaw_rate,
        x_std=xs,
        y_std=ys,
        yaw_std=e.yaw_std,
        speed_std=e.speed_std,
        length=e.length,
        width=e.width,
    )
    objs = []
    poses = (
        _objects_wgs84(rec.objects, origin)
        if rec.frame == "wgs84" and len(rec.objects) > 4
        else [_pose_to_local(o, rec.frame, origin) for o in rec.objects]
    )
    for o, (ox, oy, oyaw, ovx, ovy) in zip(rec.objects, poses):
        objs.append(
            models.PerceivedObject(
                object_id=o.id,
                x=ox,
                y=oy,
                vx=ovx,
                vy=ovy,
                yaw=oyaw,
                length=o.length,
                width=o.width,
                x_std=o.x_std or 0.0,
                y_std=o.y_std or 0.0,
                existence_confidence=o.confidence,
                classification=o.object_class,
                measurement_age_ms=o.age_ms,
            )
        )
    sens = rec.sensors if rec.sensors is not None else (sensors if sensors is not None else [models.SensorInfo()])
    return models.AgentView(
        station_id=station_id,
        time_ns=rec.stamp_ns,
        source=models.SourceKind.REAL,
        ego=ego,
        sensors=list(sens),
        objects=objs,
    )


def local_record_from_wire(
    ego: models.OriginatingVehicle, objects: list[models.PerceivedObject], stamp_ns: int
) -> dict:
    """A local-frame record dict from wire-model ego/objects (for the Python API)."""
    e = ego.model_dump()
    ed = {
        "x": e["x"],
        "y": e["y"],
        "yaw": e["yaw"],
        "vx": e["vx"],
        "vy": e["vy"],
        "yaw_rate": e["yaw_rate"],
        "x_std": e["x_std"],
        "y_std": e["y_std"],
        "yaw_std": e["yaw_std"],
        "speed_std": e["speed_std"],
        "length": e["length"],
        "width": e["width"],
    }
    objs = [
        {
            "id": o.object_id,
            "x": o.x,
            "y": o.y,
            "yaw": o.yaw,
            "vx": o.vx,
            "vy": o.vy,
            "length": o.length,
            "width": o.width,
            "x_std": o.x_std,
            "y_std": o.y_std,
            "confidence": o.existence_confidence,
            "class": int(o.classification),
            "age_ms": o.measurement_age_ms,
        }
        for o in objects
    ]
    return {"v": RECORD_VERSION, "stamp": int(stamp_ns), "frame": "local", "ego": ed, "objects": objs}
