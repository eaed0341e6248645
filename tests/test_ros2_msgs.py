"""ROS 2 message layouts made without ROS: etsi_its_cpm_ts_msgs from the ETSI ASN.1, and the key
names of rmw_zenoh and zenoh-bridge-ros2dds."""

from __future__ import annotations

import pytest
from helpers.etsi_asn1 import asn1_dir

from cp_agent.ros2 import etsi_msgs, topics, types
from cp_bench.etsi import synthetic_cpm
from cp_schemas.etsi import asn1
from cp_schemas.etsi.codec import EtsiCodec
from cp_schemas.etsi.convert import GeoContext
from cp_schemas.geodesy import Origin


def test_generated_cpm_types_follow_the_etsi_its_messages_rules() -> None:
    defs = etsi_msgs.definitions(asn1_dir())
    assert len(defs) == 120  # every type a CollectivePerceptionMessage reaches
    p = "etsi_its_cpm_ts_msgs/"
    assert defs[p + "msg/Latitude"] == "int32 value\n"
    assert defs[p + "msg/TimestampIts"] == "uint64 value\n"
    assert defs[p + "msg/ObjectClass"].splitlines()[:2] == [
        "uint8 choice",
        p + "TrafficParticipantType vehicle_sub_class",
    ]
    po = defs[p + "msg/PerceivedObject"].splitlines()
    assert po[:3] == [
        p + "Identifier2B object_id",
        "bool object_id_is_present",
        p + "DeltaTimeMilliSecondSigned measurement_delta_time",
    ]
    assert defs[p + "msg/WrappedCpmContainer"].splitlines()[1:] == [
        p + f"{c} container_data_{etsi_msgs.snake(c)}" for c in etsi_msgs.CONTAINERS
    ]
    assert defs[p + "msg/VruClusterProfiles"] == "uint8[] value\nuint8 bits_unused\n"


def test_ros_cpm_cdr_round_trips_to_the_same_etsi_values() -> None:
    d = asn1_dir()
    spec = asn1.load(d)
    etsi = EtsiCodec(spec, GeoContext(Origin(48.2656, 11.6707, 480.0), utc_offset_ns=1_797_163_200 * 10**9))
    value = spec.compiled.decode("CollectivePerceptionMessage", etsi.encode(synthetic_cpm(6)))
    for w in value["payload"]["cpmContainers"]:
        w["containerData"] = spec.compiled.decode(etsi_msgs.CONTAINERS[w["containerId"] - 1], w["containerData"])
    ts = types.typestore()
    msgtype = etsi_msgs.register(ts, d)
    cdr = types.encode(etsi_msgs.RosBuilder(ts, d).build("CollectivePerceptionMessage", value), msgtype)
    assert cdr[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation, as ROS 2 sends it
    assert etsi_msgs.to_asn1(types.decode(cdr, msgtype), d) == value


def test_key_names_of_rmw_zenoh_and_the_dds_bridge() -> None:
    z = topics.KeyStyle("rmw_zenoh", domain=7)
    assert z.subscribe_key("/robot/odom", types.ODOMETRY) == "7/robot/odom/nav_msgs::msg::dds_::Odometry_/*"
    assert z.publish_key("/map", types.OCCUPANCY_GRID) == (
        "7/map/nav_msgs::msg::dds_::OccupancyGrid_/" + types.typestore().hash_rihs01(types.OCCUPANCY_GRID)
    )
    b = topics.KeyStyle("bridge")
    assert b.subscribe_key("/robot/odom", types.ODOMETRY) == "robot/odom"
    assert topics.KeyStyle("bridge", namespace="/fleet/").publish_key("/map", types.OCCUPANCY_GRID) == "fleet/map"
    with pytest.raises(ValueError, match="ROS 2 topic"):
        z.subscribe_key("/bad topic", types.ODOMETRY)
