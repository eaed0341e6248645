"""``cp-agent --source real --input rosbag2:PATH``: a recorded ROS 2 drive as a real vehicle.

A rosbag2 (sqlite3 or MCAP storage, read with ``rosbags``, no ROS install) holds the ego pose
(``nav_msgs/Odometry``, ``geometry_msgs/PoseWithCovarianceStamped``, or ``sensor_msgs/NavSatFix``
with ``sensor_msgs/Imu`` or the course over ground for the heading) and the detections
(``vision_msgs/Detection3DArray``): the live ROS 2 door's messages, converted by its code
(``cp_agent.ros2.convert``) into the record every real input feeds to the intake.

Timing: messages are fed at their recorded spacing (the bag's log times), or back to back with
``--as-fast-as-possible``. Stamps (``--bag-stamps``):

* ``now`` (the default with recorded timing): the whole recording is moved by one constant, the
  wall clock at the first message minus that message's log time. A CPM then carries the time its
  measurement would have had if the drive were happening now: the spacing of the stamps and the
  recorded latency (log time - header stamp) are kept, the intake's stamp window and the fusion's
  age window (``--max-age-ms``, 500 ms) admit them, and the drive joins a live cp-sim run.
* ``recorded`` (the default, and the only choice, with ``--as-fast-as-possible``): the header
  stamps unchanged, for recording or offline fusion on the drive's own time line; the intake's
  age bound is then off (a live fusion would find them stale).

Problems with the bag itself (no such bag, a damaged one, a missing topic, a topic of another
type) stop cp-agent before it starts with one line naming the bag, topic and flag. A message
that cannot be used is counted by reason in the status line and skipped: ``bad_cdr``,
``bad_message``, ``no_ego``, ``no_fix``, ``unknown_frame``; damage met mid-bag is ``bad_bag``
and ends the feed after the messages read so far.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cp_schemas.errors import ConfigurationError, StorageError
from cp_schemas.geodesy import Origin

from ..ros2 import convert, types
from . import rosbag_ego

PREFIX = "rosbag2:"


@dataclass
class BagSettings:
    path: Path
    ego_topic: str
    ego_type: str
    objects_topic: str | None = "/detections"
    imu_topic: str | None = None
    world_frame: str = "map"
    body_frame: str = "base_link"
    ros_origin: Origin | None = None
    gnss_frame: Origin | None = None  # where NavSatFix fixes are placed: --ros-origin, else --origin
    stamps: str = "now"
    afap: bool = False


def add_arguments(g: argparse._ArgumentGroup) -> None:
    g.add_argument(
        "--ros-navsat-topic",
        default="",
        help="rosbag2: ego position from this sensor_msgs/NavSatFix topic instead of odometry "
        "(needs --origin or --ros-origin; heading from --ros-imu-topic or the course over ground)",
    )
    g.add_argument(
        "--ros-imu-topic", default="", help="rosbag2: sensor_msgs/Imu topic, the heading for --ros-navsat-topic"
    )
    g.add_argument(
        "--as-fast-as-possible",
        action="store_true",
        help="rosbag2: feed the bag's messages back to back instead of at their recorded spacing",
    )
    g.add_argument(
        "--bag-stamps",
        choices=["now", "recorded"],
        default=None,
        help="rosbag2: 'now': the recording moved so its first message is now (admitted by a live "
        "fusion; default with recorded timing); 'recorded': the header stamps as recorded "
        "(default with --as-fast-as-possible)",
    )


def _topic(name: str) -> str:
    return "/" + name.strip().strip("/")


def _ego_choice(args: argparse.Namespace) -> tuple[str, str, str]:
    """(topic, type, flag) of the ego source: pose, else NavSatFix, else odometry."""
    for flag, attr, msgtype in (
        ("--ros-pose-topic", "ros_pose_topic", types.POSE_COV),
        ("--ros-navsat-topic", "ros_navsat_topic", rosbag_ego.NAVSAT),
        ("--ros-odom-topic", "ros_odom_topic", types.ODOMETRY),
    ):
        if getattr(args, attr, ""):
            return _topic(getattr(args, attr)), msgtype, flag
    raise ConfigurationError(
        "--input rosbag2 needs an ego topic: --ros-odom-topic, --ros-pose-topic or --ros-navsat-topic"
    )


def from_args(args: argparse.Namespace) -> BagSettings:
    """The bag's settings from cp-agent's flags; the bag is opened and its topics checked now."""
    path = Path(str(args.input).strip()[len(PREFIX) :])
    ego_topic, ego_type, _ = _ego_choice(args)
    try:
        ros_origin = Origin.parse(args.ros_origin) if args.ros_origin else None
        origin = Origin.parse(args.origin) if args.origin else None
    except ValueError as e:
        raise ConfigurationError(str(e)) from None
    stamps = args.bag_stamps or ("recorded" if args.as_fast_as_possible else "now")
    if args.as_fast_as_possible and stamps == "now":
        raise ConfigurationError(
            "--as-fast-as-possible feeds the drive faster than it happened, so its stamps cannot follow "
            "the wall clock: use --bag-stamps recorded (the default with it), or drop --as-fast-as-possible"
        )
    s = BagSettings(
        path=path,
        ego_topic=ego_topic,
        ego_type=ego_type,
        objects_topic=_topic(args.ros_objects_topic) if args.ros_objects_topic else None,
        imu_topic=_topic(args.ros_imu_topic) if args.ros_imu_topic and ego_type == rosbag_ego.NAVSAT else None,
        world_frame=args.ros_world_frame,
        body_frame=args.ros_body_frame,
        ros_origin=ros_origin,
        gnss_frame=ros_origin or origin,
        stamps=stamps,
        afap=bool(args.as_fast_as_possible),
    )
    if ego_type == rosbag_ego.NAVSAT and s.gnss_frame is None:
        raise ConfigurationError("--ros-navsat-topic needs --origin LAT,LON[,ALT] (or --ros-origin): fixes are WGS84")
    reader = open_bag(path)
    try:
        check_topics(reader, path, wanted(s, args))
    finally:
        reader.close()
    return s


def wanted(s: BagSettings, args: argparse.Namespace | None = None) -> list[tuple[str, str, str]]:
    """(topic, type, flag) of every topic the drive is read from."""
    _, _, ego_flag = _ego_choice(args) if args is not None else ("", "", "the ego topic")
    out = [(s.ego_topic, s.ego_type, ego_flag)]
    if s.objects_topic:
        out.append((s.objects_topic, types.DETECTIONS, "--ros-objects-topic"))
    if s.imu_topic:
        out.append((s.imu_topic, rosbag_ego.IMU, "--ros-imu-topic"))
    return out


def open_bag(path: Path) -> Any:
    """An open ``rosbags`` AnyReader on the bag directory (or the directory of a storage file in it)."""
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise ConfigurationError(f"--input rosbag2:{path}: no such bag (a rosbag2 directory with metadata.yaml)")
    if path.is_file():
        if not (path.parent / "metadata.yaml").is_file():
            raise ConfigurationError(
                f"--input rosbag2:{path}: a rosbag2 is a directory with metadata.yaml; give that directory"
            )
        path = path.parent
    try:
        reader = AnyReader([path], default_typestore=types.typestore())
        reader.open()
    except Exception as e:  # rosbags, sqlite3, yaml and mcap errors alike: the bag cannot be read
        raise StorageError(f"rosbag2 {path}: cannot read the bag ({type(e).__name__}: {str(e)[:300]})") from None
    return reader


def check_topics(reader: Any, path: Path, want: list[tuple[str, str, str]]) -> None:
    have: dict[str, set[str]] = {}
    for c in reader.connections:
        have.setdefault(_topic(c.topic), set()).add(c.msgtype)
    listing = ", ".join(f"{t} ({', '.join(sorted(m))})" for t, m in sorted(have.items())) or "no topics"
    for topic, msgtype, flag in want:
        if topic not in have:
            hint = " ('' for none)" if flag == "--ros-objects-topic" else ""
            raise ConfigurationError(f"rosbag2 {path}: no topic {topic} ({flag}{hint}); the bag has: {listing}")
        if msgtype not in have[topic]:
            raise ConfigurationError(
                f"rosbag2 {path}: topic {topic} ({flag}) is {', '.join(sorted(have[topic]))}, "
                f"but {flag} reads {msgtype}"
            )


class _Pace:
    """Recorded spacing (or none), and the constant that moves bag time to now."""

    def __init__(self, afap: bool, stop: threading.Event) -> None:
        self.afap, self.stop = afap, stop
        self.t0: int | None = None
        self.offset_ns = 0

    def wait(self, ts: int) -> bool:
        """Until the message logged at ``ts`` is due; False when stopped meanwhile."""
        if self.t0 is None:
            self.t0, self._mono0 = ts, time.monotonic()
            self.offset_ns = time.time_ns() - ts
        if self.afap:
            return not self.stop.is_set()
        delay = self._mono0 + (ts - self.t0) / 1e9 - time.monotonic()
        return not self.stop.wait(delay) if delay > 0 else not self.stop.is_set()


class BagReader:
    """Reads the bag on its own thread and hands records (and counted refusals) to the handler."""

    kind = "rosbag2"

    def __init__(self, handler, log: logging.Logger, settings: BagSettings) -> None:
        self.handler, self.log, self.s = handler, log, settings
        self.eof = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._role = {(settings.ego_topic, settings.ego_type): "ego"}
        if settings.objects_topic:
            self._role[(settings.objects_topic, types.DETECTIONS)] = "objects"
        if settings.imu_topic:
            self._role[(settings.imu_topic, rosbag_ego.IMU)] = "imu"
        self._gnss = rosbag_ego.GnssEgo(settings.gnss_frame) if settings.gnss_frame else None
        self._ego: dict | None = None
        self.counts: Counter[str] = Counter()
        self.records = 0
        self.offset_ns = 0
        self.describe = (
            f"rosbag2 {settings.path}: ego {settings.ego_topic} ({settings.ego_type})"
            + (f", objects {settings.objects_topic}" if settings.objects_topic else "")
            + (f", heading {settings.imu_topic}" if settings.imu_topic else "")
            + (", as fast as possible" if settings.afap else ", recorded timing")
            + f", stamps {settings.stamps}"
        )

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="real-rosbag2", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        pace = _Pace(self.s.afap, self._stop)
        try:
            reader = open_bag(self.s.path)
        except (StorageError, ConfigurationError) as e:  # gone or damaged since it was checked
            self.handler(str(e).encode(), f"rosbag2 {self.s.path}", "bad_bag")
            self.eof = True
            return
        n = 0
        try:
            conns = [c for c in reader.connections if (_topic(c.topic), c.msgtype) in self._role]
            for conn, ts, raw in reader.messages(connections=conns):
                if not pace.wait(ts):
                    break
                self.offset_ns = pace.offset_ns if self.s.stamps == "now" else 0
                self._message(reader, conn, ts, raw)
                n += 1
            self.log.info(
                "rosbag2 %s: end of the bag after %d messages (%s), %d records",
                self.s.path,
                n,
                ", ".join(f"{t}: {k}" for t, k in sorted(self.counts.items())),
                self.records,
            )
        except Exception as e:  # damage met mid-bag: what was read so far stands
            self.handler(
                f"bag unreadable after {n} messages: {type(e).__name__}: {str(e)[:200]}".encode(),
                f"rosbag2 {self.s.path}",
                "bad_bag",
            )
        finally:
            reader.close()
            self.eof = True

    def _message(self, reader: Any, conn: Any, ts: int, raw: bytes) -> None:
        topic = _topic(conn.topic)
        self.counts[topic] += 1
        where = f"rosbag2 {topic} #{self.counts[topic]}"
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as e:
            self.handler(f"{conn.msgtype}: {type(e).__name__}: {str(e)[:120]}".encode(), where, "bad_cdr")
            return
        try:
            self._use(self._role[(topic, conn.msgtype)], msg, ts, where)
        except convert.RosRejected as e:
            self.handler(str(e).encode(), where, e.reason)
        except (AttributeError, TypeError, ValueError, IndexError, OverflowError) as e:
            self.handler(f"{conn.msgtype}: {type(e).__name__}: {str(e)[:120]}".encode(), where, "bad_message")

    def _use(self, role: str, msg: Any, ts: int, where: str) -> None:
        if role == "imu":
            assert self._gnss is not None  # an IMU topic is read only with NavSatFix
            self._gnss.imu(msg)
            return
        t = convert.stamp_ns(msg.header) or ts  # an unset header stamp: the log time
        if role == "ego":
            if self.s.ego_type == rosbag_ego.NAVSAT:
                assert self._gnss is not None  # from_args makes NavSatFix need a frame
                self._ego = self._gnss.fix(msg, t)
            else:
                self._ego = convert.ego_from_odometry(msg, with_twist=self.s.ego_type == types.ODOMETRY)
            if self.s.objects_topic is None:
                self._emit(t, self._ego, [], where)
            return
        if self._ego is None:
            self.handler(b"detections before any ego message", where, "no_ego")
            return
        objs = convert.objects_from_detections(msg, self._ego, self.s.world_frame, self.s.body_frame)
        self._emit(t, self._ego, objs, where)

    def _emit(self, t_ns: int, ego: dict, objects: list[dict], where: str) -> None:
        import json

        rec = convert.record(t_ns + self.offset_ns, ego, objects, self.s.ros_origin)
        self.records += 1
        self.handler(json.dumps(rec).encode(), where, "record")

    def close(self) -> None:
        self._stop.set()
