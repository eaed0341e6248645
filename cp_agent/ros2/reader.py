"""``cp-agent --source real --input ros2``: a ROS 2 vehicle's topics in, the fused grid out.

In: ego from ``nav_msgs/Odometry`` (or ``geometry_msgs/PoseWithCovarianceStamped``), objects
from ``vision_msgs/Detection3DArray``, CDR on the Zenoh keys of rmw_zenoh or
zenoh-bridge-ros2dds (``topics.KeyStyle``). Each detection array (or, without a detection
topic, each ego message) becomes one record with the latest ego state and goes through the
same intake as every other real input (units, stamps, GNSS gate, stall watch).
Out: each fused grid of ``cp/<s>/grid/<region>`` as ``nav_msgs/OccupancyGrid`` CDR on
``--ros-grid-topic`` for RViz.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import threading
from dataclasses import dataclass

from cp_schemas import keys
from cp_schemas.errors import ConfigurationError
from cp_schemas.geodesy import Origin

from . import convert, topics, types


@dataclass
class Ros2Settings:
    keys: topics.KeyStyle
    odom_topic: str = "/odom"
    pose_topic: str | None = None
    objects_topic: str | None = "/detections"
    grid_topic: str | None = "/cp/fused_grid"
    grid_region: str = "main"
    world_frame: str = "map"
    body_frame: str = "base_link"
    ros_origin: Origin | None = None
    cpm_topic: str | None = None
    asn1_dir: str | None = None


def add_arguments(g: argparse._ArgumentGroup) -> None:
    g.add_argument(
        "--ros-keys",
        choices=["rmw_zenoh", "bridge"],
        default="rmw_zenoh",
        help="ros2: key names of rmw_zenoh (<domain>/<topic>/<type>/<hash>) or zenoh-bridge-ros2dds "
        "([<namespace>/]<topic>)",
    )
    g.add_argument(
        "--ros-domain",
        type=int,
        default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0),
        help="ros2: ROS_DOMAIN_ID (rmw_zenoh keys)",
    )
    g.add_argument("--ros-namespace", default="", help="ros2: the bridge's --namespace (bridge keys)")
    g.add_argument("--ros-odom-topic", default="/odom", help="ros2: nav_msgs/Odometry topic ('' for none)")
    g.add_argument(
        "--ros-pose-topic", default="", help="ros2: geometry_msgs/PoseWithCovarianceStamped topic, instead of odometry"
    )
    g.add_argument(
        "--ros-objects-topic", default="/detections", help="ros2: vision_msgs/Detection3DArray topic ('' for none)"
    )
    g.add_argument(
        "--ros-cpm-topic",
        default="",
        help="ros2: etsi_its_cpm_ts_msgs/CollectivePerceptionMessage topic of the vehicle's own CPMs "
        "('' for none; needs --asn1-dir and --origin)",
    )
    g.add_argument(
        "--asn1-dir",
        default=None,
        help="ros2: ETSI CPM ASN.1 directory the CPM message types are made from (default $CP_ETSI_ASN1)",
    )
    g.add_argument(
        "--ros-grid-topic",
        default="/cp/fused_grid",
        help="ros2: where the fused grid goes as nav_msgs/OccupancyGrid ('' for nowhere)",
    )
    g.add_argument("--ros-world-frame", default="map", help="ros2: frame of odometry poses and world-frame boxes")
    g.add_argument("--ros-body-frame", default="base_link", help="ros2: the vehicle frame (boxes relative to ego)")
    g.add_argument(
        "--ros-origin",
        default=None,
        metavar="LAT,LON[,ALT]",
        help="ros2: WGS84 point of the ROS world frame's (0, 0) (default: it is the scenario's map frame)",
    )


def from_args(args: argparse.Namespace) -> Ros2Settings:
    try:
        style = topics.KeyStyle(args.ros_keys, args.ros_domain, args.ros_namespace)
        origin = Origin.parse(args.ros_origin) if args.ros_origin else None
        s = Ros2Settings(
            style,
            odom_topic=args.ros_odom_topic or "",
            pose_topic=args.ros_pose_topic or None,
            objects_topic=args.ros_objects_topic or None,
            grid_topic=args.ros_grid_topic or None,
            world_frame=args.ros_world_frame,
            body_frame=args.ros_body_frame,
            ros_origin=origin,
            cpm_topic=args.ros_cpm_topic or None,
            asn1_dir=args.asn1_dir,
        )
        for t in (s.pose_topic or s.odom_topic, s.objects_topic, s.grid_topic, s.cpm_topic):
            if t:
                style.subscribe_key(t, types.ODOMETRY)  # validates the name
    except ValueError as e:
        raise ConfigurationError(str(e)) from None
    if not (s.pose_topic or s.odom_topic or s.cpm_topic):
        raise ConfigurationError("--input ros2 needs --ros-odom-topic, --ros-pose-topic or --ros-cpm-topic")
    if s.cpm_topic and not args.origin:
        raise ConfigurationError("--ros-cpm-topic needs --origin LAT,LON[,ALT] (ETSI positions are WGS84)")
    return s


class Ros2Reader:
    """Subscribes the vehicle's topics and hands records to the real source's handler."""

    kind = "ros2"

    def __init__(
        self, handler, log: logging.Logger, bus, scenario: str, settings: Ros2Settings, map_origin: Origin | None = None
    ) -> None:
        self.handler, self.log, self.bus, self.scenario, self.s = handler, log, bus, scenario, settings
        self.eof = False
        self._lock = threading.Lock()
        self._ego: dict | None = None
        self._ego_ns = 0
        self._subs: list = []
        self._grid_seq = 0
        self.grids_sent = 0
        self._shift = (0.0, 0.0)
        if settings.ros_origin is not None and map_origin is not None:
            lat, lon, _ = map_origin.to_geodetic(0.0, 0.0)
            self._shift = settings.ros_origin.to_local(float(lat), float(lon))
        ego_type = types.POSE_COV if settings.pose_topic else types.ODOMETRY
        ego_topic = settings.pose_topic or settings.odom_topic
        self.ego_key = settings.keys.subscribe_key(ego_topic, ego_type) if ego_topic else None
        self._ego_type = ego_type
        self.cpm_key = self._etsi = None
        if settings.cpm_topic:
            self._etsi = _RosCpm(settings.asn1_dir, map_origin)
            self.cpm_key = settings.keys.subscribe_key(settings.cpm_topic, self._etsi.msgtype)
        self.objects_key = (
            settings.keys.subscribe_key(settings.objects_topic, types.DETECTIONS) if settings.objects_topic else None
        )
        self.grid_key = (
            settings.keys.publish_key(settings.grid_topic, types.OCCUPANCY_GRID) if settings.grid_topic else None
        )
        self.describe = (
            f"ros2 {settings.keys.flavour} ego {self.ego_key}"
            + (f", cpm {self.cpm_key}" if self.cpm_key else "")
            + (f", objects {self.objects_key}" if self.objects_key else "")
            + (f", grid -> {self.grid_key}" if self.grid_key else "")
        )

    def start(self) -> None:
        types.typestore()  # register types before the first sample arrives
        s = self.bus.session
        if self.ego_key:
            self._subs.append(s.declare_subscriber(self.ego_key, self._on_ego))
        if self.cpm_key:
            self._subs.append(s.declare_subscriber(self.cpm_key, self._on_cpm))
        if self.objects_key:
            self._subs.append(s.declare_subscriber(self.objects_key, self._on_objects))
        if self.grid_key:
            self._grid_pub = s.declare_publisher(self.grid_key)
            self._subs.append(s.declare_subscriber(keys.grid(self.scenario, self.s.grid_region), self._on_grid))

    def _decode(self, sample, msgtype: str, where: str):
        try:
            return types.decode(sample.payload.to_bytes(), msgtype)
        except Exception as e:
            self.handler(f"{type(e).__name__}: {str(e)[:120]}".encode(), where, "bad_cdr")
            return None

    def _on_ego(self, sample) -> None:
        msg = self._decode(sample, self._ego_type, f"ros2 {sample.key_expr}")
        if msg is None:
            return
        ego = convert.ego_from_odometry(msg, with_twist=self._ego_type == types.ODOMETRY)
        t = convert.stamp_ns(msg.header)
        with self._lock:
            self._ego, self._ego_ns = ego, t
        if self.objects_key is None:
            self._emit(t, ego, [], f"ros2 {sample.key_expr}")

    def _on_cpm(self, sample) -> None:
        where = f"ros2 {sample.key_expr}"
        assert self._etsi is not None  # subscribed only when the CPM topic is set
        msg = self._decode(sample, self._etsi.msgtype, where)
        if msg is None:
            return
        try:
            cpm = self._etsi.convert(msg)
        except Exception as e:
            self.handler(str(e)[:200].encode(), where, getattr(e, "reason", "bad_etsi_cpm"))
            return
        from cp_schemas import codec

        self.handler(codec.encode(cpm), where, "cpm")

    def _on_objects(self, sample) -> None:
        where = f"ros2 {sample.key_expr}"
        msg = self._decode(sample, types.DETECTIONS, where)
        if msg is None:
            return
        with self._lock:
            ego = self._ego
        if ego is None:
            self.handler(b"detections before any ego message", where, "no_ego")
            return
        try:
            objs = convert.objects_from_detections(msg, ego, self.s.world_frame, self.s.body_frame)
        except convert.RosRejected as e:
            self.handler(str(e).encode(), where, e.reason)
            return
        self._emit(convert.stamp_ns(msg.header), ego, objs, where)

    def _emit(self, t_ns: int, ego: dict, objects: list[dict], where: str) -> None:
        rec = convert.record(t_ns, ego, objects, self.s.ros_origin)
        self.handler(json.dumps(rec).encode(), where, "record")

    def _on_grid(self, sample) -> None:
        from cp_schemas import codec, models

        try:
            fused = codec.decode(models.FusedGrid, sample.payload.to_bytes())
            occ = convert.occupancy_grid(fused, self.s.world_frame, self._shift)
            payload = types.encode(occ, types.OCCUPANCY_GRID)
        except Exception as e:
            self.log.warning("fused grid not forwarded to ROS 2: %s", e)
            return
        kw = {}
        if self.s.keys.flavour == "rmw_zenoh":
            kw["attachment"] = topics.rmw_zenoh_attachment(
                self._grid_seq, fused.header.generation_time_ns, b"cp-hybrid-grid"
            )
        self._grid_pub.put(payload, **kw)
        self._grid_seq += 1
        self.grids_sent += 1

    def close(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        self._subs.clear()


class _RosCpm:
    """etsi_its_cpm_ts_msgs CPMs -> project CPMs, through the ETSI codec's conversion."""

    def __init__(self, asn1_dir: str | None, map_origin: Origin | None) -> None:
        from cp_schemas.etsi import asn1
        from cp_schemas.etsi.codec import EtsiCodec
        from cp_schemas.etsi.convert import GeoContext

        from . import etsi_msgs

        spec = asn1.load(asn1_dir)  # Asn1Missing (Unavailable) names the flag and the variable
        if map_origin is None:
            raise ConfigurationError("--ros-cpm-topic needs --origin LAT,LON[,ALT]")
        self.dir = spec.directory
        self.msgtype = etsi_msgs.register(types.typestore(), self.dir)
        self.codec = EtsiCodec(spec, GeoContext(map_origin, utc_offset_ns=0))
        self._to_asn1 = etsi_msgs.to_asn1

    def convert(self, msg):
        from cp_schemas import models
        from cp_schemas.etsi.codec import DecodedCpm

        v = self._to_asn1(msg, self.dir)
        mgmt = v["payload"]["managementContainer"]
        containers = {w["containerId"]: w["containerData"] for w in v["payload"]["cpmContainers"]}
        seg = mgmt.get("segmentationInfo")
        d = DecodedCpm(
            v["header"]["stationId"], mgmt, containers, (seg["thisMsgNo"], seg["totalMsgNo"]) if seg else None
        )
        cpm, _ = self.codec.to_cpm(d, seq=0, source=models.SourceKind.REAL)
        return cpm
