"""Make a small rosbag2 of one vehicle's drive in a SUMO run: its pose and what it sees.

    cp-sim --mode client --connect tcp/127.0.0.1:7447 --duration 60 &
    python -m cp_agent.real.make_bag --out drive-bag --station-id 1 --seconds 20 \\
        --mode client --connect tcp/127.0.0.1:7447

Subscribes to the vehicle's views (``cp/<s>/view/<id>``, what cp-sim's virtual sensors give
it) and writes, per view, ``nav_msgs/Odometry`` on ``/odom`` (pose in ``map`` = the scenario's
map frame, twist in ``base_link``, covariances from the view's stds) and
``vision_msgs/Detection3DArray`` on ``/detections`` (boxes in ``base_link``, class as the
``ObjectClass`` number, id as the object id), the messages ``cp-agent --input ros2`` and
``--input rosbag2:PATH`` read. Stamps are the views' times moved so the first is the wall clock
when it arrived (lockstep runs stamp from 0); detections are logged 1 ms after their pose, like a
perception stack answering the localization. ``--storage`` sqlite3 or mcap (rosbag2's default
since Iron). Twenty seconds of the roundabout are about 0.3 MB.
"""

from __future__ import annotations

import argparse
import math
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from cp_schemas import cli, keys, models
from cp_schemas.errors import ConfigurationError, StorageError, Unavailable

from ..ros2 import types

ODOM_TOPIC, DETECTIONS_TOPIC = "/odom", "/detections"
LOG_LATENCY_NS = 1_000_000
"""Detections are logged this long after the pose of the same instant."""


def _pose(T: Any, x: float, y: float, yaw: float) -> Any:
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
    )


def _header(T: Any, t_ns: int, frame: str) -> Any:
    stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def _cov(*diag: tuple[int, float]) -> np.ndarray:
    c = np.zeros(36)
    for i, std in diag:
        c[i] = std * std
    return c


def odometry(view: models.AgentView, t_ns: int) -> Any:
    """The view's ego state as Odometry: pose in ``map``, twist (body frame) in ``base_link``."""
    T = types.typestore().types
    e = view.ego
    c, s = math.cos(e.yaw), math.sin(e.yaw)
    V = T["geometry_msgs/msg/Vector3"]
    twist = T["geometry_msgs/msg/Twist"](
        linear=V(x=c * e.vx + s * e.vy, y=-s * e.vx + c * e.vy, z=0.0), angular=V(x=0.0, y=0.0, z=e.yaw_rate)
    )
    return T[types.ODOMETRY](
        header=_header(T, t_ns, "map"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=_pose(T, e.x, e.y, e.yaw), covariance=_cov((0, e.x_std), (7, e.y_std), (35, e.yaw_std))
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=_cov((0, e.speed_std))),
    )


def detections(view: models.AgentView, t_ns: int) -> Any:
    """The view's objects as a Detection3DArray, boxes relative to the vehicle (``base_link``)."""
    T = types.typestore().types
    e = view.ego
    c, s = math.cos(e.yaw), math.sin(e.yaw)
    out = []
    for o in view.objects:
        dx, dy = o.x - e.x, o.y - e.y
        pose = _pose(T, c * dx + s * dy, -s * dx + c * dy, o.yaw - e.yaw)
        hyp = T["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=T["vision_msgs/msg/ObjectHypothesis"](
                class_id=str(int(o.classification)), score=float(o.existence_confidence)
            ),
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=_cov((0, max(o.x_std, o.y_std)))),
        )
        box = T["vision_msgs/msg/BoundingBox3D"](
            center=pose, size=T["geometry_msgs/msg/Vector3"](x=o.length, y=o.width, z=1.5)
        )
        out.append(
            T["vision_msgs/msg/Detection3D"](
                header=_header(T, t_ns, "base_link"), results=[hyp], bbox=box, id=str(o.object_id)
            )
        )
    return T[types.DETECTIONS](header=_header(T, t_ns, "base_link"), detections=out)


def bag_times(views: list[models.AgentView], now_ns: int | None = None) -> list[int]:
    """Each view's stamp in the bag: UTC stamps as they are, a run's own clock (from 0) moved to now."""
    if not views:
        return []
    t0 = views[0].time_ns
    shift = 0 if t0 > 10**18 else (time.time_ns() if now_ns is None else now_ns) - t0
    return [v.time_ns + shift for v in views]


def write_bag(path: Path, views: list[models.AgentView], storage: str = "mcap") -> int:
    """``/odom`` and ``/detections`` of every view into a new rosbag2 at ``path``; the message count."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = types.typestore()
    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
    try:
        writer = Writer(path, version=9, storage_plugin=plugin)
        writer.open()
    except Exception as e:
        raise StorageError(f"cannot write the bag {path}: {e}") from None
    n = 0
    try:
        odom = writer.add_connection(ODOM_TOPIC, types.ODOMETRY, typestore=ts)
        dets = writer.add_connection(DETECTIONS_TOPIC, types.DETECTIONS, typestore=ts)
        for view, t in zip(views, bag_times(views), strict=True):
            writer.write(odom, t, types.encode(odometry(view, t), types.ODOMETRY))
            writer.write(dets, t + LOG_LATENCY_NS, types.encode(detections(view, t), types.DETECTIONS))
            n += 2
    finally:
        writer.close()
    return n


def collect_views(bus: Any, scenario: str, station_id: int, seconds: float, timeout_s: float, log) -> list:
    """The vehicle's views in time order until they span ``seconds`` (or the run ends)."""
    key = keys.view(scenario, station_id)
    inbox = bus.subscribe(key)
    log.info("waiting for views on %s (start cp-sim now, if it is not running)", key)
    views: list[models.AgentView] = []
    last = time.monotonic()
    try:
        while True:
            r = inbox.get(timeout=0.2)
            if r is not None and isinstance(r.msg, models.AgentView):
                if not views or r.msg.time_ns > views[-1].time_ns:
                    views.append(r.msg)
                    last = time.monotonic()
                if (views[-1].time_ns - views[0].time_ns) / 1e9 >= seconds:
                    return views
            elif time.monotonic() - last > timeout_s:
                if not views:
                    raise Unavailable(
                        f"no view on {key} in {timeout_s:g} s: is cp-sim running on this bus, "
                        f"and is vehicle {station_id} connected (cp-sim --connected)?"
                    )
                log.warning("views stopped after %.1f s of drive (of %g s asked)", _span(views), seconds)
                return views
    finally:
        inbox.close()


def _span(views: list[models.AgentView]) -> float:
    return (views[-1].time_ns - views[0].time_ns) / 1e9 if views else 0.0


def build_parser() -> argparse.ArgumentParser:
    p = cli.parser(
        "python -m cp_agent.real.make_bag",
        "Record one vehicle of a running cp-sim as a rosbag2 (Odometry on /odom, vision_msgs "
        "Detection3DArray on /detections) for cp-agent --source real --input rosbag2:PATH.",
    )
    p.add_argument("--out", type=Path, required=True, help="the bag directory to create")
    p.add_argument("--force", action="store_true", help="replace --out if it is a rosbag2 already")
    p.add_argument("--station-id", type=int, default=1, help="the connected vehicle whose drive is recorded")
    p.add_argument("--seconds", type=float, default=20.0, help="length of the drive, simulated seconds")
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap", help="rosbag2 storage plugin")
    p.add_argument("--timeout", type=float, default=60.0, help="give up after this many wall seconds without a view")
    return p


@cli.entry_point("make_bag")
def main(argv: list[str] | None = None) -> int:
    from cp_schemas.bus import Bus, bus_config_from_args

    args = build_parser().parse_args(argv)
    log = cli.setup_logging(args.log_level, "make_bag")
    if args.out.exists():
        if not (args.force and (args.out / "metadata.yaml").is_file()):
            raise ConfigurationError(
                f"--out {args.out} exists already: give a new directory"
                + ("" if args.force else ", or --force to replace a bag")
            )
        shutil.rmtree(args.out)
    if args.seconds <= 0 or args.timeout <= 0:
        raise ConfigurationError("--seconds and --timeout must be > 0")
    with Bus(bus_config_from_args(args)) as bus:
        views = collect_views(bus, args.scenario, args.station_id, args.seconds, args.timeout, log)
    n = write_bag(args.out, views, args.storage)
    size = sum(f.stat().st_size for f in args.out.rglob("*") if f.is_file())
    print(f"{args.out}: {n} messages ({len(views)} poses + detections, {_span(views):.1f} s, {args.storage}, {size} B)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
