"""ROS 2 topic names as Zenoh keys, for the two ways ROS 2 reaches Zenoh.

* **rmw_zenoh** (ROS 2's Zenoh middleware, Jazzy and later): a topic's samples are on
  ``<domain>/<topic>/<dds type name>/<type hash>``, e.g.
  ``0/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc9…``, payload CDR; the attachment carries the
  publisher's sequence number, timestamp and GID. We subscribe with ``*`` for the hash (any
  version of the type) and publish with the hash rosbags computes (REP 2011, RIHS01).
* **zenoh-bridge-ros2dds** (DDS-based ROS 2, any distribution): ``[<namespace>/]<topic>``, e.g.
  ``odom`` or ``robot1/odom`` with the bridge's ``--namespace robot1``; payload CDR.

Topic names are given ROS-style (``/odom``, ``/robot1/perception/objects``); leading and
trailing slashes are dropped for the key.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from typing import Literal

from . import types

Flavour = Literal["rmw_zenoh", "bridge"]
_TOPIC = re.compile(r"^/?[A-Za-z_~][A-Za-z0-9_/]*$")


def _clean(topic: str) -> str:
    if not _TOPIC.match(topic) or "//" in topic:
        raise ValueError(f"not a ROS 2 topic name: {topic!r}")
    return topic.strip("/")


@dataclass(frozen=True)
class KeyStyle:
    """How topic names become keys: ``flavour``, the ROS domain (rmw_zenoh) or namespace (bridge)."""

    flavour: Flavour = "rmw_zenoh"
    domain: int = 0
    namespace: str = ""

    def subscribe_key(self, topic: str, msgtype: str) -> str:
        t = _clean(topic)
        if self.flavour == "rmw_zenoh":
            return f"{self.domain}/{t}/{types.dds_type_name(msgtype)}/*"
        return f"{self.namespace.strip('/')}/{t}" if self.namespace else t

    def publish_key(self, topic: str, msgtype: str) -> str:
        t = _clean(topic)
        if self.flavour == "rmw_zenoh":
            return f"{self.domain}/{t}/{types.dds_type_name(msgtype)}/{types.typestore().hash_rihs01(msgtype)}"
        return f"{self.namespace.strip('/')}/{t}" if self.namespace else t


def rmw_zenoh_attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """The attachment rmw_zenoh puts on each sample: int64 sequence number, int64 source
    timestamp (ns), then the 16-byte publisher GID (length-prefixed, as zenoh-ext serializes)."""
    return struct.pack("<qqB", int(seq), int(stamp_ns), 16) + bytes(gid[:16]).ljust(16, b"\0")
