"""The ROS 2 message types we read and write, as a rosbags typestore (pure Python, no ROS).

rosbags ships the ROS 2 core interfaces (nav_msgs, geometry_msgs, std_msgs, ...). Perception
messages it lacks are registered here from their .msg text: ``vision_msgs`` (4.x, the ROS 2
Humble/Jazzy layout). A CDR layout follows from the field list alone, so the text below must
match the upstream interface field for field (names, types, order).
"""

from __future__ import annotations

from functools import lru_cache

ODOMETRY = "nav_msgs/msg/Odometry"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
DETECTIONS = "vision_msgs/msg/Detection3DArray"

VISION_MSGS = {
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/Detection3D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox3D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection3DArray": "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n",
}


@lru_cache(maxsize=1)
def typestore():
    """ROS 2 Jazzy's interfaces plus vision_msgs (registered once)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    add: dict = {}
    for name, text in VISION_MSGS.items():
        add.update(get_types_from_msg(text, name))
    ts.register(add)
    return ts


def dds_type_name(msgtype: str) -> str:
    """``nav_msgs/msg/Odometry`` -> ``nav_msgs::msg::dds_::Odometry_`` (the name rmw_zenoh keys use)."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def decode(raw: bytes, msgtype: str):
    return typestore().deserialize_cdr(bytes(raw), msgtype)


def encode(msg, msgtype: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msgtype))
