"""A ROS 2 vehicle without ROS: Odometry + vision_msgs detections as CDR (made by rosbags) on the
Zenoh keys of rmw_zenoh or zenoh-bridge-ros2dds -> cp-agent --input ros2 -> CPMs on the bus ->
cp-fusion -> the fused grid back as nav_msgs/OccupancyGrid CDR, decoded by rosbags."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import console

from cp_agent.ros2 import topics, types
from cp_schemas import keys, models
from cp_schemas.bus import Bus, BusConfig

SCEN = "ros"
STATION = 200


def _time(t_ns: int):
    return types.typestore().types["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)


def _header(t_ns: int, frame: str):
    return types.typestore().types["std_msgs/msg/Header"](stamp=_time(t_ns), frame_id=frame)


def _pose(T, x: float, y: float, yaw: float):
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
    )


def odometry(t_ns: int, x: float, speed: float) -> bytes:
    T = types.typestore().types
    cov = [0.0] * 36
    cov[0] = cov[7] = 0.05**2
    msg = T[types.ODOMETRY](
        header=_header(t_ns, "map"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(T, x, 0.0, 0.0), covariance=np.array(cov)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=T["geometry_msgs/msg/Vector3"](x=speed, y=0.0, z=0.0),
                angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            ),
            covariance=np.zeros(36),
        ),
    )
    return types.encode(msg, types.ODOMETRY)


def detections(t_ns: int, ego_x: float) -> bytes:
    T = types.typestore().types

    def det(frame: str, x: float, y: float, size: tuple[float, float], cls: str, ident: str):
        hyp = T["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=T["vision_msgs/msg/ObjectHypothesis"](class_id=cls, score=0.9),
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(T, x, y, 0.0), covariance=np.zeros(36)),
        )
        box = T["vision_msgs/msg/BoundingBox3D"](
            center=_pose(T, x, y, 0.0), size=T["geometry_msgs/msg/Vector3"](x=size[0], y=size[1], z=1.5)
        )
        return T["vision_msgs/msg/Detection3D"](header=_header(t_ns, frame), results=[hyp], bbox=box, id=ident)

    msg = T[types.DETECTIONS](
        header=_header(t_ns, "base_link"),
        detections=[
            det("base_link", 12.0, 0.0, (4.5, 1.8), "car", "7"),  # 12 m ahead of the vehicle
            det("map", ego_x - 10.0, 8.0, (0.6, 0.6), "pedestrian", "walker-1"),  # in the world frame
        ],
    )
    return types.encode(msg, types.DETECTIONS)


@pytest.mark.parametrize(
    "style",
    [topics.KeyStyle("rmw_zenoh", domain=3), topics.KeyStyle("bridge", namespace="car1")],
    ids=["rmw_zenoh", "zenoh-bridge-ros2dds"],
)
def test_ros2_topics_in_occupancy_grid_out(router: str, procs, tmp_path: Path, style: topics.KeyStyle) -> None:
    common = ["--scenario", SCEN, "--connect", router, "--mode", "client"]
    flags = (
        ["--ros-keys", "rmw_zenoh", "--ros-domain", "3"]
        if style.flavour == "rmw_zenoh"
        else ["--ros-keys", "bridge", "--ros-namespace", "car1"]
    )
    agent = procs.start(
        console("cp-agent"),
        *common,
        "--station-id",
        str(STATION),
        "--source",
        "real",
        "--input",
        "ros2",
        *flags,
        "--status-every",
        "1",
        name="agent",
    )
    procs.start(
        console("cp-fusion"),
        *common,
        "--grid-size",
        "200",
        "--resolution",
        "0.5",
        "--clock",
        "wall",
        "--max-age-ms",
        "2000",
        name="fusion",
    )
    odom_key = style.publish_key("/odom", types.ODOMETRY)
    det_key = style.publish_key("/detections", types.DETECTIONS)
    if style.flavour == "rmw_zenoh":
        assert odom_key.startswith("3/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_")
    else:
        assert (odom_key, det_key) == ("car1/odom", "car1/detections")
    grids_back = []
    with Bus(BusConfig(mode="client", connect=[router])) as bus:
        occ_sub = bus.session.declare_subscriber(
            style.subscribe_key("/cp/fused_grid", types.OCCUPANCY_GRID),
            lambda s: grids_back.append((str(s.key_expr), s.payload.to_bytes())),
        )
        cpm_in = bus.subscribe(keys.cpm(SCEN, STATION), maxsize=1000)
        ready = time.monotonic() + 30
        while "real vehicle input: ros2" not in procs.output(agent) and time.monotonic() < ready:
            time.sleep(0.1)  # the agent has subscribed its topics
        time.sleep(0.5)
        s = bus.session
        deadline = time.monotonic() + 40
        i = 0
        while time.monotonic() < deadline and (i < 15 or len(grids_back) < 3):
            t = time.time_ns()
            x = 0.1 * i
            s.put(odom_key, odometry(t, x, 1.0))
            s.put(det_key, detections(t + 1_000_000, x))
            if i == 5:
                s.put(det_key, b"\x00\x01\x00\x00garbage")  # bad CDR: counted, the agent goes on
            i += 1
            time.sleep(0.1)
        cpms = [r.msg for r in cpm_in.drain() if r.ok]
        occ_sub.undeclare()
    out = procs.output(agent)
    assert agent.poll() is None, out
    assert cpms and all(c.source == models.SourceKind.REAL and len(c.objects) == 2 for c in cpms)
    car = cpms[-1].objects[0]
    assert car.x == pytest.approx(cpms[-1].originating_vehicle.x + 12.0, abs=1e-6) and car.y == pytest.approx(0.0)
    assert car.classification == models.ObjectClass.PASSENGER_CAR and car.object_id == 7
    assert cpms[-1].objects[1].classification == models.ObjectClass.PEDESTRIAN
    assert len(grids_back) >= 3, out[-3000:]
    key, raw = grids_back[-1]
    if style.flavour == "rmw_zenoh":
        assert key.startswith("3/cp/fused_grid/nav_msgs::msg::dds_::OccupancyGrid_/RIHS01_")
    grid = types.decode(raw, types.OCCUPANCY_GRID)  # rosbags reads what RViz would
    assert grid.header.frame_id == "map" and grid.info.width == 200 and grid.info.height == 200
    res, ox, oy = grid.info.resolution, grid.info.origin.position.x, grid.info.origin.position.y
    cell = lambda x, y: int(grid.data[int((y - oy) / res) * grid.info.width + int((x - ox) / res)])  # noqa: E731
    ego_x = cpms[-1].originating_vehicle.x
    assert cell(ego_x + 12.0, 0.0) >= 60 and 0 <= cell(ego_x + 6.0, 0.0) <= 40
    assert cell(-45.0, -45.0) == -1  # outside the vehicle's 50 m: no information
    assert "bad_cdr" in out


def _ros_cpm_builder():
    from helpers.etsi_asn1 import asn1_dir

    from cp_agent.ros2 import etsi_msgs
    from cp_schemas.etsi import asn1
    from cp_schemas.etsi.codec import EtsiCodec
    from cp_schemas.etsi.convert import GeoContext
    from cp_schemas.geodesy import Origin

    d = asn1_dir()
    spec = asn1.load(d)
    etsi = EtsiCodec(spec, GeoContext(Origin.parse("48.2656,11.6707,480"), utc_offset_ns=0))
    builder = etsi_msgs.RosBuilder(types.typestore(), d)
    msgtype = etsi_msgs.register(types.typestore(), d)

    def ros_cpm(t_ns: int, ego_x: float) -> bytes:
        """The vehicle's CPM as etsi_its_cpm_ts_msgs CDR (built from the UPER one's values)."""
        cpm = models.CPM(
            header=models.Header(station_id=STATION, generation_time_ns=t_ns, seq=0),
            originating_vehicle=models.OriginatingVehicle(x=ego_x, y=0.0, x_std=0.05, y_std=0.05),
            objects=[models.PerceivedObject(object_id=3, x=ego_x + 12.0, y=0.0, x_std=0.1, y_std=0.1)],
        )
        value = spec.compiled.decode("CollectivePerceptionMessage", etsi.encode(cpm))
        for w in value["payload"]["cpmContainers"]:
            w["containerData"] = spec.compiled.decode(etsi_msgs.CONTAINERS[w["containerId"] - 1], w["containerData"])
        return types.encode(builder.build("CollectivePerceptionMessage", value), msgtype)

    return ros_cpm, msgtype, d


def test_ros2_etsi_cpm_topic_to_grid(router: str, procs, tmp_path: Path) -> None:
    ros_cpm, msgtype, asn1_path = _ros_cpm_builder()
    style = topics.KeyStyle("rmw_zenoh", domain=0)
    common = ["--scenario", SCEN, "--connect", router, "--mode", "client"]
    agent = procs.start(
        console("cp-agent"),
        *common,
        "--station-id",
        str(STATION),
        "--source",
        "real",
        "--input",
        "ros2",
        "--ros-odom-topic",
        "",
        "--ros-objects-topic",
        "",
        "--ros-cpm-topic",
        "/etsi/cpm",
        "--asn1-dir",
        str(asn1_path),
        "--origin",
        "48.2656,11.6707,480",
        name="agent",
    )
    procs.start(
        console("cp-fusion"),
        *common,
        "--grid-size",
        "200",
        "--resolution",
        "0.5",
        "--clock",
        "wall",
        "--max-age-ms",
        "2000",
        name="fusion",
    )
    cpm_key = style.publish_key("/etsi/cpm", msgtype)
    assert "etsi_its_cpm_ts_msgs::msg::dds_::CollectivePerceptionMessage_" in cpm_key
    grids_back = []
    with Bus(BusConfig(mode="client", connect=[router])) as bus:
        occ_sub = bus.session.declare_subscriber(
            style.subscribe_key("/cp/fused_grid", types.OCCUPANCY_GRID),
            lambda s: grids_back.append(s.payload.to_bytes()),
        )
        cpm_in = bus.subscribe(keys.cpm(SCEN, STATION), maxsize=1000)
        ready = time.monotonic() + 30
        while "real vehicle input: ros2" not in procs.output(agent) and time.monotonic() < ready:
            time.sleep(0.1)
        time.sleep(0.5)
        deadline = time.monotonic() + 40
        i = 0
        while time.monotonic() < deadline and (i < 10 or len(grids_back) < 3):
            bus.session.put(cpm_key, ros_cpm(time.time_ns(), 0.1 * i))
            i += 1
            time.sleep(0.1)
        cpms = [r.msg for r in cpm_in.drain() if r.ok]
        occ_sub.undeclare()
    out = procs.output(agent)
    assert agent.poll() is None and cpms, out
    last = cpms[-1]
    assert last.source == models.SourceKind.REAL and len(last.objects) == 1
    assert last.objects[0].x - last.originating_vehicle.x == pytest.approx(12.0, abs=0.02)
    assert len(grids_back) >= 3, out[-3000:]
    grid = types.decode(grids_back[-1], types.OCCUPANCY_GRID)
    res, ox, oy = grid.info.resolution, grid.info.origin.position.x, grid.info.origin.position.y
    at = int((0.0 - oy) / res) * grid.info.width + int((last.objects[0].x - ox) / res)
    assert int(grid.data[at]) >= 60
