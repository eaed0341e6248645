"""A recorded ROS 2 drive as a real vehicle: ``cp-agent --source real --input rosbag2:PATH``.

The bags are real rosbag2 directories written by ``rosbags`` (sqlite3 and MCAP storage); the
end-to-end one is made by ``python -m cp_agent.real.make_bag`` from a real SUMO run of cp-sim's
roundabout, and fused by a real cp-fusion on a real router.
"""

from __future__ import annotations

import logging
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import console

from cp_agent.real import make_bag, rosbag, rosbag_ego
from cp_agent.ros2 import types
from cp_schemas import grids, keys, models
from cp_schemas.bus import Bus, BusConfig
from cp_schemas.geodesy import Origin

SCEN = "bagdrive"
STATION = 100
T0 = 1_800_000_000 * 10**9  # bag stamps: a UTC time, as a recording host writes them
ORIGIN = "48.2656,11.6707,480"


def _views(n: int = 30) -> list[models.AgentView]:
    """A vehicle on a circle of 30 m at 8 m/s, seeing a car and a pedestrian."""
    out = []
    for k in range(n):
        a = 0.2 + 8.0 / 30.0 * 0.1 * k
        x, y, yaw = 30 * math.cos(a), 30 * math.sin(a), a + math.pi / 2
        ego = models.OriginatingVehicle(
            x=x, y=y, yaw=yaw, vx=-8 * math.sin(a), vy=8 * math.cos(a), yaw_rate=8 / 30, x_std=0.1, y_std=0.1
        )
        objs = [
            models.PerceivedObject(object_id=7, x=x + 5.0, y=y - 2.0, yaw=0.3, classification=models.ObjectClass.BUS),
            models.PerceivedObject(
                object_id=9, x=1.0, y=-4.0, length=0.6, width=0.6, classification=models.ObjectClass.PEDESTRIAN
            ),
        ]
        out.append(models.AgentView(station_id=1, time_ns=T0 + k * 100_000_000, ego=ego, objects=objs))
    return out


def _settings(path: Path, **kw) -> rosbag.BagSettings:
    base = {"path": path, "ego_topic": "/odom", "ego_type": types.ODOMETRY, "stamps": "recorded", "afap": True}
    return rosbag.BagSettings(**{**base, **kw})


def _read(s: rosbag.BagSettings) -> list[tuple[str, str, bytes]]:
    """Everything the reader hands to the real source: (kind, where, payload)."""
    got: list[tuple[str, str, bytes]] = []
    r = rosbag.BagReader(lambda p, where, kind: got.append((kind, where, p)), logging.getLogger("test"), s)
    r._run()  # on this thread: the same code the reader's thread runs
    assert r.eof
    return got


def _write(path: Path, storage: str, topics: dict[str, str], msgs: list[tuple[str, int, bytes]]) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer

    w = Writer(path, version=9, storage_plugin={"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage])
    w.open()
    conns = {t: w.add_connection(t, m, typestore=types.typestore()) for t, m in topics.items()}
    for topic, t, raw in msgs:
        w.write(conns[topic], t, raw)
    w.close()
    return path


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_both_storages_give_the_drive_as_recorded(tmp_path: Path, storage: str) -> None:
    import json

    views = _views()
    bag = tmp_path / f"drive-{storage}"
    assert make_bag.write_bag(bag, views, storage) == 60
    assert any(bag.glob("*.mcap" if storage == "mcap" else "*.db3"))
    got = _read(_settings(bag))
    assert [k for k, _, _ in got] == ["record"] * 30
    for (_, where, raw), v in zip(got, views, strict=True):
        rec = json.loads(raw)
        assert where.startswith("rosbag2 /detections #") and rec["stamp"] == v.time_ns and rec["frame"] == "local"
        e = rec["ego"]
        assert (e["x"], e["y"]) == pytest.approx((v.ego.x, v.ego.y), abs=1e-9)
        assert math.remainder(e["yaw"] - v.ego.yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        assert (e["vx"], e["vy"], e["yaw_rate"]) == pytest.approx((v.ego.vx, v.ego.vy, v.ego.yaw_rate), abs=1e-9)
        assert e["x_std"] == pytest.approx(0.1)
        objs = rec["objects"]  # boxes were written in base_link: back in the map frame
        assert [(o["id"], o["class"]) for o in objs] == [
            (7, int(models.ObjectClass.BUS)),
            (9, int(models.ObjectClass.PEDESTRIAN)),
        ]
        for o, w in zip(objs, v.objects, strict=True):
            assert (o["x"], o["y"]) == pytest.approx((w.x, w.y), abs=1e-9)
        assert (objs[1]["length"], objs[1]["width"]) == pytest.approx((0.6, 0.6))


def _navsat(T, t: int, lat: float, lon: float, status: int = 0):
    return types.encode(
        T[rosbag_ego.NAVSAT](
            header=make_bag._header(T, t, "gnss"),
            status=T["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
            latitude=lat,
            longitude=lon,
            altitude=480.0,
            position_covariance=np.array([0.04, 0, 0, 0, 0.09, 0, 0, 0, 1.0]),
            position_covariance_type=2,
        ),
        rosbag_ego.NAVSAT,
    )


def _imu(T, t: int, yaw: float):
    Q, V = T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]
    return types.encode(
        T[rosbag_ego.IMU](
            header=make_bag._header(T, t, "imu"),
            orientation=Q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
            orientation_covariance=np.array([0, 0, 0, 0, 0, 0, 0, 0, 0.0004]),
            angular_velocity=V(x=0.0, y=0.0, z=0.05),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=V(x=0.0, y=0.0, z=0.0),
            linear_acceleration_covariance=np.zeros(9),
        ),
        rosbag_ego.IMU,
    )


@pytest.mark.parametrize("imu", [True, False], ids=["imu-heading", "course-over-ground"])
def test_navsatfix_with_a_heading_source(tmp_path: Path, imu: bool) -> None:
    import json

    T = types.typestore().types
    o = Origin.parse(ORIGIN)
    pts = [o.to_geodetic(10.0 + 1.0 * k, 5.0 + 1.0 * k) for k in range(6)]  # north-east at 14.1 m/s
    msgs = [
        ("/fix", T0 + k * 100_000_000, _navsat(T, T0 + k * 100_000_000, float(p[0]), float(p[1])))
        for k, p in enumerate(pts)
    ]
    msgs.insert(3, ("/fix", T0 + 250_000_000, _navsat(T, T0 + 250_000_000, 0.0, 0.0, status=-1)))
    topics = {"/fix": rosbag_ego.NAVSAT}
    if imu:
        topics["/imu"] = rosbag_ego.IMU
        msgs.insert(0, ("/imu", T0 - 1, _imu(T, T0 - 1, 0.5)))
    bag = _write(tmp_path / "gnss", "mcap", topics, msgs)
    s = _settings(
        bag,
        ego_topic="/fix",
        ego_type=rosbag_ego.NAVSAT,
        objects_topic=None,
        imu_topic="/imu" if imu else None,
        gnss_frame=o,
    )
    got = _read(s)
    assert [k for k, _, _ in got] == ["record"] * 3 + ["no_fix"] + ["record"] * 3
    recs = [json.loads(p)["ego"] for k, _, p in got if k == "record"]
    for k, e in enumerate(recs):
        assert (e["x"], e["y"]) == pytest.approx((10.0 + k, 5.0 + k), abs=1e-6)
        assert (e["x_std"], e["y_std"]) == pytest.approx((0.2, 0.3))
    assert (recs[1]["vx"], recs[1]["vy"]) == pytest.approx((10.0, 10.0), abs=1e-6)
    want_yaw = o.yaw_to_map(float(pts[1][0]), float(pts[1][1]), 0.5) if imu else math.pi / 4
    assert recs[1]["yaw"] == pytest.approx(want_yaw, abs=1e-6)
    assert recs[1]["yaw_rate"] == pytest.approx(0.05 if imu else 0.0)


def test_bad_messages_are_counted_by_reason_and_the_drive_goes_on(tmp_path: Path) -> None:
    views = _views(4)
    odo = [types.encode(make_bag.odometry(v, v.time_ns), types.ODOMETRY) for v in views]
    det = [types.encode(make_bag.detections(v, v.time_ns), types.DETECTIONS) for v in views]
    stray = make_bag.detections(views[2], views[2].time_ns)
    stray.detections[0].header.frame_id = "lidar_top"
    msgs = [
        ("/detections", T0 - 5, det[0]),  # before any pose
        ("/odom", T0, odo[0]),
        ("/detections", T0 + 1, det[0]),
        ("/odom", T0 + 100_000_000, b"\x00\x01\x00\x00garbage"),  # not CDR of Odometry
        ("/detections", T0 + 100_000_001, det[1]),
        ("/odom", T0 + 200_000_000, odo[2]),
        ("/detections", T0 + 200_000_001, types.encode(stray, types.DETECTIONS)),  # a frame with no TF here
        ("/odom", T0 + 300_000_000, odo[3]),
        ("/detections", T0 + 300_000_001, det[3]),
    ]
    bag = _write(tmp_path / "bad-msgs", "sqlite3", {"/odom": types.ODOMETRY, "/detections": types.DETECTIONS}, msgs)
    got = _read(_settings(bag))
    assert [(k, w) for k, w, _ in got] == [
        ("no_ego", "rosbag2 /detections #1"),
        ("record", "rosbag2 /detections #2"),
        ("bad_cdr", "rosbag2 /odom #2"),
        ("record", "rosbag2 /detections #3"),  # with the last good pose
        ("unknown_frame", "rosbag2 /detections #4"),
        ("record", "rosbag2 /detections #5"),
    ]
    assert b"nav_msgs/msg/Odometry" in got[2][2] and b"'lidar_top'" in got[4][2]


def _agent(*extra: str) -> subprocess.CompletedProcess:
    """cp-agent on a bag that is refused before it connects (no bus needed)."""
    cmd = [
        console("cp-agent"),
        "--station-id",
        str(STATION),
        "--source",
        "real",
        *extra,
        "--connect",
        "tcp/127.0.0.1:9",
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_a_bag_that_cannot_be_used_is_one_clear_line(tmp_path: Path) -> None:
    bag = tmp_path / "drive"
    make_bag.write_bag(bag, _views(5), "mcap")
    broken = tmp_path / "broken"
    make_bag.write_bag(broken, _views(5), "mcap")
    mcap = next(broken.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])  # a recorder that died
    cases = [
        (["--input", f"rosbag2:{tmp_path / 'none'}"], 2, "no such bag"),
        (["--input", f"rosbag2:{broken}"], 3, f"rosbag2 {broken}: cannot read the bag"),
        (
            ["--input", f"rosbag2:{bag}", "--ros-objects-topic", "/perception/objects"],
            2,
            "no topic /perception/objects (--ros-objects-topic",
        ),
        (
            ["--input", f"rosbag2:{bag}", "--ros-pose-topic", "/odom"],
            2,
            "topic /odom (--ros-pose-topic) is nav_msgs/msg/Odometry, but --ros-pose-topic reads "
            "geometry_msgs/msg/PoseWithCovarianceStamped",
        ),
        (["--input", f"rosbag2:{bag}", "--ros-navsat-topic", "/fix"], 2, "--ros-navsat-topic needs --origin"),
        (["--input", f"rosbag2:{bag}", "--as-fast-as-possible", "--bag-stamps", "now"], 2, "--bag-stamps recorded"),
    ]
    for args, code, text in cases:
        r = _agent(*args)
        assert r.returncode == code and text in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert (
        "the bag has: /detections (vision_msgs/msg/Detection3DArray), /odom (nav_msgs/msg/Odometry)"
        in _agent("--input", f"rosbag2:{bag}", "--ros-odom-topic", "/localization/odom").stderr
    )


def _bag_poses(bag: Path) -> tuple[list[tuple[int, float, float, float]], int]:
    """(header stamp, x, y, yaw) of every /odom message, and the number of /detections messages."""
    from cp_agent.ros2 import convert

    reader = rosbag.open_bag(bag)
    poses, n_det = [], 0
    try:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/odom":
                p = msg.pose.pose
                poses.append((convert.stamp_ns(msg.header), p.position.x, p.position.y, convert.yaw_of(p.orientation)))
            else:
                n_det += 1
    finally:
        reader.close()
    return poses, n_det


def _occupied_near(g: models.FusedGrid, x: float, y: float, r: float) -> float:
    p = grids.array_from_grid(g.grid, "occupancy")
    res, ox, oy = g.grid.cell_size.x, g.grid.pose.position.x, g.grid.pose.position.y
    rows, cols = np.mgrid[0 : p.shape[0], 0 : p.shape[1]]
    near = np.hypot(ox + (cols + 0.5) * res - x, oy + (rows + 0.5) * res - y) <= r
    return float(p[near].max())


def _make_drive(procs, common: list[str], bag: Path, seconds: float) -> None:
    """make_bag records vehicle 1 of a real SUMO run of the roundabout."""
    maker = procs.start(
        sys.executable,
        "-m",
        "cp_agent.real.make_bag",
        *common,
        "--out",
        str(bag),
        "--seconds",
        str(seconds),
        name="make_bag",
    )
    procs.wait_output(maker, "waiting for views", timeout=60)
    sim = procs.start(console("cp-sim"), *common, "--duration", "60", "--quiet", name="sim")
    assert maker.wait(timeout=300) == 0, procs.output(maker)[-3000:] + procs.output(sim)[-3000:]
    sim.terminate()
    assert f"{bag}: " in procs.output(maker)


def test_a_recorded_drive_is_fused_as_a_real_vehicle(router: str, procs, tmp_path: Path) -> None:
    common = ["--scenario", "roundabout", "--connect", router, "--mode", "client"]
    bag = tmp_path / "drive"
    _make_drive(procs, common, bag, 6.0)
    poses, n_det = _bag_poses(bag)
    assert n_det == len(poses) >= 60
    fusion = procs.start(console("cp-fusion"), *common, "--clock", "wall", name="fusion")  # default age window
    procs.wait_output(fusion, "region main:", timeout=60)
    with Bus(BusConfig(mode="client", connect=[router])) as bus:
        cpm_in = bus.subscribe(keys.cpm("roundabout", STATION))
        grid_in = bus.subscribe(keys.grid("roundabout"))
        agent = procs.start(
            console("cp-agent"),
            *common,
            "--station-id",
            str(STATION),
            "--source",
            "real",
            "--input",
            f"rosbag2:{bag}",
            "--status-every",
            "1",
            name="agent",
        )
        assert agent.wait(timeout=180) == 0, procs.output(agent)[-3000:]
        fused: list[models.FusedGrid] = []
        while True:  # the grids up to the first one the drive has left
            r = grid_in.get(timeout=30)
            assert r is not None, "cp-fusion published no grid after the drive ended"
            if isinstance(r.msg, models.FusedGrid):
                if STATION not in r.msg.header.agents and fused:
                    break
                if STATION in r.msg.header.agents:
                    fused.append(r.msg)
        cpms = {c.header.seq: c for c in (r.msg for r in cpm_in.drain() if r.ok)}
    out = procs.output(agent)
    assert f"stopped: generated={n_det} sent={n_det} dropped=0" in out, out[-3000:]
    assert "rejected=0" in out and "real input rejected" not in out  # each record made a CPM
    # every CPM is the bag's pose k (seq k), its stamp the bag's moved by one constant to now
    offsets = set()
    for seq, c in cpms.items():
        t, x, y, yaw = poses[seq]
        ov = c.originating_vehicle
        assert c.source == models.SourceKind.REAL and c.header.station_id == STATION
        assert (ov.x, ov.y) == pytest.approx((x, y), abs=1e-6) and math.remainder(ov.yaw - yaw, 2 * math.pi) == (
            pytest.approx(0.0, abs=1e-6)
        )
        offsets.add(c.header.generation_time_ns - t)
    assert len(offsets) == 1 and len(cpms) >= n_det // 2
    assert abs(next(iter(offsets)) - (fused[0].header.generation_time_ns - poses[0][0])) < 60 * 10**9
    # the fused grids name the station and the CPM they took from it; its footprint is occupied there
    checked = 0
    for g in fused:
        (ref,) = [i for i in g.header.inputs if i.station_id == STATION]
        c = cpms.get(ref.seq)
        if c is None:
            continue
        assert ref.generation_time_ns == c.header.generation_time_ns
        ov = c.originating_vehicle
        dt = (g.header.generation_time_ns - ref.generation_time_ns) / 1e9
        x, y = ov.x + ov.vx * dt, ov.y + ov.vy * dt
        if max(abs(x), abs(y)) < 95.0:  # the vehicle on the grid (the drive starts outside it)
            assert _occupied_near(g, x, y, 2.0) > 0.6, (g.header.seq, x, y)
            checked += 1
    assert checked >= 10, (checked, len(fused))


def test_damage_met_mid_bag_ends_the_feed_counted(tmp_path: Path) -> None:
    bag = tmp_path / "damaged"
    make_bag.write_bag(bag, _views(), "mcap")
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 2000] = b"\xff" * 2000  # the chunk's records; the summary at the end still reads
    mcap.write_bytes(bytes(data))
    got = _read(_settings(bag))
    assert [(k, w) for k, w, _ in got] == [("bad_bag", f"rosbag2 {bag}")]
    assert got[0][2].startswith(b"bag unreadable after 0 messages: ")
