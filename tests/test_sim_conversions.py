"""SUMO angle / front-bumper conversions, against known poses and against a real SUMO run."""

import math
import subprocess
import textwrap

import numpy as np
import pytest
import sumolib

from sim_bridge.world.conversions import (
    centre_to_front,
    front_to_centre,
    sumo_angle_to_yaw,
    wrap_angle,
    yaw_to_sumo_angle,
)
from sim_bridge.world.sumo_world import SumoWorld


@pytest.mark.parametrize(
    "angle,yaw",
    [
        (0.0, math.pi / 2),
        (90.0, 0.0),
        (180.0, -math.pi / 2),
        (270.0, math.pi),
        (45.0, math.pi / 4),
        (135.0, -math.pi / 4),
        (360.0, math.pi / 2),
        (-90.0, math.pi),
    ],
)
def test_angle_to_yaw_known(angle, yaw):
    assert sumo_angle_to_yaw(angle) == pytest.approx(yaw, abs=1e-12)


def test_wrap_is_half_open():
    w = wrap_angle(np.array([math.pi, -math.pi, 3 * math.pi, 0.0, 2 * math.pi + 0.1]))
    assert np.allclose(w, [math.pi, math.pi, math.pi, 0.0, 0.1])
    assert np.all(w > -math.pi) and np.all(w <= math.pi)


def test_yaw_angle_roundtrip():
    yaws = np.linspace(-math.pi + 1e-6, math.pi, 37)
    assert np.allclose(sumo_angle_to_yaw(yaw_to_sumo_angle(yaws)), yaws)
    assert yaw_to_sumo_angle(0.0) == pytest.approx(90.0)
    assert yaw_to_sumo_angle(math.pi / 2) == pytest.approx(0.0)
    assert yaw_to_sumo_angle(-math.pi / 2) == pytest.approx(180.0)


def test_front_centre_known_and_inverse():
    # heading north (yaw pi/2), 4 m long: the centre is 2 m south of the front bumper
    cx, cy = front_to_centre(10.0, 20.0, math.pi / 2, 4.0)
    assert (cx, cy) == pytest.approx((10.0, 18.0))
    # heading west: the centre is east of the front
    cx, cy = front_to_centre(0.0, 0.0, math.pi, 5.0)
    assert (cx, cy) == pytest.approx((2.5, 0.0))
    rng = np.random.default_rng(0)
    x, y, yaw, L = rng.normal(size=50), rng.normal(size=50), rng.uniform(-3, 3, 50), rng.uniform(3, 12, 50)
    fx, fy = centre_to_front(*front_to_centre(x, y, yaw, L), yaw, L)
    assert np.allclose(fx, x) and np.allclose(fy, y)


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    d = tmp_path_factory.mktemp("straight")
    (d / "s.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/><node id="b" x="300" y="0"/></nodes>')
    (d / "s.edg.xml").write_text('<edges><edge id="e" from="a" to="b" numLanes="1" speed="10"/></edges>')
    subprocess.run(
        [
            sumolib.checkBinary("netconvert"),
            "-n",
            str(d / "s.nod.xml"),
            "-e",
            str(d / "s.edg.xml"),
            "-o",
            str(d / "s.net.xml"),
            "--offset.disable-normalization",
            "true",
            "--no-warnings",
            "true",
        ],
        check=True,
        capture_output=True,
    )
    (d / "s.rou.xml").write_text(
        textwrap.dedent("""\
        <routes>
          <vType id="truck" length="12.0" width="2.5" accel="1" decel="4" sigma="0"/>
          <vType id="connected" length="4.0" width="1.8" sigma="0"/>
          <vehicle id="t1" type="truck" depart="0" departSpeed="5" departPos="20"><route edges="e"/></vehicle>
        </routes>""")
    )
    (d / "s.sumocfg").write_text(
        textwrap.dedent("""\
        <configuration><input><net-file value="s.net.xml"/><route-files value="s.rou.xml"/></input>
        <time><step-length value="0.1"/></time></configuration>""")
    )
    return d / "s.sumocfg"


def test_front_bumper_in_real_sumo(straight):
    with SumoWorld(straight, seed=3, connected="ids:t1") as w:
        w.step(20)
        v = w.vehicles
        assert list(v["id"]) == ["t1"]
        r = v[0]
        tr = w.traci
        lane_shape = np.array(tr.lane.getShape("e_0"))
        front_x = lane_shape[0, 0] + tr.vehicle.getLanePosition("t1")
        # SUMO's getPosition is the front bumper ...
        assert tr.vehicle.getPosition("t1")[0] == pytest.approx(front_x, abs=1e-6)
        # ... and the world reports the centre, half a length behind, heading east
        assert r["yaw"] == pytest.approx(0.0, abs=1e-9)
        assert r["x"] == pytest.approx(front_x - 6.0, abs=1e-6)
        assert r["y"] == pytest.approx(lane_shape[0, 1], abs=1e-6)
        assert r["vx"] == pytest.approx(tr.vehicle.getSpeed("t1"), abs=1e-9) and abs(r["vy"]) < 1e-9
        assert r["length"] == 12.0 and r["width"] == 2.5 and r["connected"] and r["station_id"] == 1


def test_external_vehicle_moves_to_centre_pose(straight):
    with SumoWorld(straight, seed=3, connected="none") as w:
        w.step(1)
        w.add_external("ext", 100.0, -1.6, 0.0, length=5.0, width=2.0)
        w.step(1)
        w.move_external("ext", 110.0, -1.6, 0.0, speed=5.0)
        w.step(1)
        r = w.vehicles[w.vehicles["id"] == "ext"][0]
        assert r["x"] == pytest.approx(110.0, abs=0.05) and r["y"] == pytest.approx(-1.6, abs=0.05)
        assert r["yaw"] == pytest.approx(0.0, abs=1e-3)
        assert r["external"] and r["connected"] and r["length"] == 5.0


def test_remove_external_vehicle_cleans_up(straight):
    with SumoWorld(straight, seed=3, connected="none") as w:
        w.step(1)
        w.add_external("ext", 100.0, -1.6, 0.0)
        w.set_station("ext", 150)
        w.step(2)
        assert w.vehicles[w.vehicles["id"] == "ext"]["station_id"][0] == 150
        w.remove_vehicle("ext")
        w.step(2)  # no "vehicle not known" from a stale subscription
        assert "ext" not in w.vehicles["id"].tolist() and "ext" not in w.stations
