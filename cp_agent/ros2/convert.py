"""ROS 2 messages -> the real-vehicle record (so every check of ``cp_agent.real.intake``
applies), and the fused grid -> ``nav_msgs/OccupancyGrid``.

Frames (REP 105): odometry poses are in the vehicle's world frame (``header.frame_id``, e.g.
``map``), twists in the body frame (``child_frame_id``, e.g. ``base_link``). Detections are
accepted in either of those two frames; anything else would need TF and is refused
(``unknown_frame``). The ROS world frame is the scenario's map frame unless ``ros_origin`` says
where its (0, 0) is in WGS84 (then records go out as WGS84 and the intake converts them).
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from cp_schemas import grids, models
from cp_schemas.geodesy import Origin

from ..real.record import CLASS_NAMES, RECORD_VERSION


class RosRejected(ValueError):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


def stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def yaw_of(q) -> float:
    """Heading (rad CCW about z) of a quaternion."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _std(cov, i: int) -> float:
    v = float(cov[i])
    return math.sqrt(v) if v > 0 and math.isfinite(v) else 0.0


def ego_from_odometry(msg, with_twist: bool = True) -> dict:
    """World-frame ego state (the record's local-frame fields) from Odometry or a PoseWithCovariance."""
    pose = msg.pose.pose
    yaw = yaw_of(pose.orientation)
    cov = msg.pose.covariance
    ego = {
        "x": float(pose.position.x),
        "y": float(pose.position.y),
        "yaw": yaw,
        "x_std": _std(cov, 0),
        "y_std": _std(cov, 7),
        "yaw_std": _std(cov, 35),
    }
    if with_twist:
        t = msg.twist.twist
        c, s = math.cos(yaw), math.sin(yaw)
        ego.update(
            vx=c * t.linear.x - s * t.linear.y,
            vy=s * t.linear.x + c * t.linear.y,
            yaw_rate=float(t.angular.z),
            speed_std=_std(msg.twist.covariance, 0),
        )
    return ego


def _class(hypotheses) -> tuple[str | int, float]:
    best = max(hypotheses, key=lambda h: h.hypothesis.score, default=None)
    if best is None:
        return "unknown", 1.0
    cid = str(best.hypothesis.class_id).strip().lower()
    score = min(1.0, max(0.0, float(best.hypothesis.score)))
    if cid.isdigit() and int(cid) in {int(c) for c in models.ObjectClass}:
        return int(cid), score
    return (cid if cid in CLASS_NAMES else "unknown"), score


def object_id(text: str, index: int) -> int:
    t = str(text).strip()
    if t.isdigit():
        return int(t) % 65536
    return zlib.crc32(t.encode()) % 65536 if t else index


def objects_from_detections(msg, ego: dict, world_frame: str, body_frame: str) -> list[dict]:
    """Detection3DArray -> record objects in the world frame (boxes in the body frame are moved
    with the ego pose)."""
    out = []
    for k, d in enumerate(msg.detections):
        frame = d.header.frame_id or msg.header.frame_id
        c = d.bbox.center
        x, y, yaw = float(c.position.x), float(c.position.y), yaw_of(c.orientation)
        if frame == body_frame:
            cy, sy = math.cos(ego["yaw"]), math.sin(ego["yaw"])
            x, y, yaw = ego["x"] + cy * x - sy * y, ego["y"] + sy * x + cy * y, yaw + ego["yaw"]
        elif frame != world_frame:
            raise RosRejected(
                "unknown_frame",
                f"detection in frame {frame!r}: send it in {world_frame!r} or {body_frame!r} (no TF here)",
            )
        cls, score = _class(d.results)
        stds = [_std(r.pose.covariance, 0) for r in d.results] or [0.0]
        out.append(
            {
                "id": object_id(d.id, k),
                "x": x,
                "y": y,
                "yaw": math.atan2(math.sin(yaw), math.cos(yaw)),
                "length": max(0.1, float(d.bbox.size.x)),
                "width": max(0.1, float(d.bbox.size.y)),
                "x_std": max(stds),
                "y_std": max(stds),
                "confidence": score,
                "class": cls,
            }
        )
    return out


def record(t_ns: int, ego: dict, objects: list[dict], ros_origin: Origin | None) -> dict:
    """The intake's record, version 1: local frame, or WGS84 when the ROS frame has its own origin."""
    if ros_origin is None:
        return {"v": RECORD_VERSION, "stamp": int(t_ns), "frame": "local", "ego": ego, "objects": objects}

    def geo(item: dict) -> dict:
        out = {k: v for k, v in item.items() if k not in ("x", "y", "yaw")}
        lat, lon, _ = ros_origin.to_geodetic(item["x"], item["y"])
        out.update(lat=float(lat), lon=float(lon), heading_deg=(90.0 - math.degrees(item["yaw"])) % 360.0)
        return out

    return {
        "v": RECORD_VERSION,
        "stamp": int(t_ns),
        "frame": "wgs84",
        "ego": geo(ego),
        "objects": [geo(o) for o in objects],
    }


def occupancy_grid(msg: models.FusedGrid, frame_id: str, shift: tuple[float, float] = (0.0, 0.0)):
    """nav_msgs/OccupancyGrid of a fused grid: 0..100 = P(occupied) in percent, -1 = no information
    (exactly 0.5). Same row-major layout (row 0 at the origin, rows along +y)."""
    from . import types

    ts = types.typestore()
    T = ts.types
    p = grids.array_from_grid(msg.grid, "occupancy")
    data = np.where(p == 0.5, -1, np.rint(np.clip(p, 0.0, 1.0) * 100.0)).astype(np.int8).ravel()
    t = msg.header.generation_time_ns
    stamp = T["builtin_interfaces/msg/Time"](sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)
    pose = msg.grid.pose
    origin = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=pose.position.x + shift[0], y=pose.position.y + shift[1], z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    info = T["nav_msgs/msg/MapMetaData"](
        map_load_time=stamp,
        resolution=float(msg.grid.cell_size.x),
        width=msg.grid.column_count,
        height=msg.grid.row_count,
        origin=origin,
    )
    return T[types.OCCUPANCY_GRID](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id), info=info, data=data
    )
