"""Virtual sensors on constructed arrays (no SUMO): occlusion, FoV, noise, determinism."""

import math

import numpy as np
import pytest

from sim_bridge.world.sensors import Occluders, SensorConfig, VirtualSensor, visible_fraction
from sim_bridge.world.state import FP_ID_BASE, make_vehicles
from sim_bridge.world.truth import GridSpec, occluder_grid, truth_grid

# A at the origin looking east; a building between x=10..20; T hidden behind it at x=30;
# B north-east of T with a clear view down onto it.
BUILDING = np.array([[10.0, -5.0], [20.0, -5.0], [20.0, 5.0], [10.0, 5.0]])


def scene():
    return make_vehicles(
        [
            dict(id="A", x=0.0, y=0.0, yaw=0.0, station_id=1, connected=True),
            dict(id="B", x=30.0, y=30.0, yaw=-math.pi / 2, station_id=2, connected=True),
            dict(id="T", x=30.0, y=0.0, yaw=0.0, vx=5.0),
        ]
    )


def noiseless(**kw):
    base = dict(p_detect=1.0, pos_std=0.0, vel_std=0.0, yaw_std=0.0)
    base.update(kw)
    return SensorConfig(**base)


def ids_of(obs):
    return set(obs.truth_ids) - {""}


def test_hidden_behind_building_seen_by_other():
    v, occ = scene(), Occluders([BUILDING], ["b"])
    a = VirtualSensor(1, noiseless(), seed=0).observe(v, 0, occ)
    b = VirtualSensor(2, noiseless(), seed=0).observe(v, 1, occ)
    assert "T" not in ids_of(a)
    assert "T" in ids_of(b) and "A" in ids_of(b)
    # without the building A sees T
    a2 = VirtualSensor(1, noiseless(), seed=0).observe(v, 0, Occluders())
    assert "T" in ids_of(a2)
    # exact values for the noiseless detection of T by B
    k = b.truth_ids.index("T")
    assert b.objects[k, :4] == pytest.approx([30.0, 0.0, 5.0, 0.0])
    assert b.object_ids[k] == v["uid"][2]


def test_occlusion_by_vehicle_and_partial_visibility():
    v = make_vehicles(
        [
            dict(id="A", x=0.0, y=0.0, yaw=0.0),
            dict(id="truck", x=10.0, y=0.0, yaw=math.pi / 2, length=12.0, width=2.5),  # a wall across
            dict(id="T", x=25.0, y=0.0, yaw=0.0),
            dict(id="U", x=25.0, y=16.0, yaw=0.0),  # partly behind the truck's end
        ]
    )
    f = visible_fraction((0.0, 0.0), 0.0, 360.0, 50.0, v[1:], v[1:], np.zeros((0, 4)), np.arange(3))
    assert f[0] == 1.0  # the truck itself
    assert f[1] == 0.0  # fully hidden
    assert 0.0 < f[2] < 1.0  # partially hidden
    obs = VirtualSensor(1, noiseless(), seed=0).observe(v, 0, None)
    assert "T" not in ids_of(obs) and "truck" in ids_of(obs)
    no_occ = VirtualSensor(1, noiseless(vehicle_occlusion=False), seed=0).observe(v, 0, None)
    assert "T" in ids_of(no_occ)


def test_fov_and_range():
    v = make_vehicles(
        [
            dict(id="A", x=0.0, y=0.0, yaw=0.0),
            dict(id="ahead", x=20.0, y=0.0),
            dict(id="behind", x=-20.0, y=0.0),
            dict(id="far", x=80.0, y=10.0),
        ]
    )
    front = VirtualSensor(1, noiseless(fov_deg=90.0, range_m=50.0), seed=0).observe(v, 0, None)
    assert ids_of(front) == {"ahead"}
    rear = VirtualSensor(1, noiseless(fov_deg=90.0, mount_yaw=math.pi), seed=0).observe(v, 0, None)
    assert ids_of(rear) == {"behind"}
    allround = VirtualSensor(1, noiseless(range_m=100.0), seed=0).observe(v, 0, None)
    assert ids_of(allround) == {"ahead", "behind", "far"}


def test_noise_statistics_match_sigma():
    v = scene()
    for sigma in (0.5, 2.0):
        cfg = SensorConfig(
            p_detect=1.0, pos_std=0.3, vel_std=0.5, yaw_std=0.1, loc_std=sigma, objects_follow_ego_error=False
        )
        s = VirtualSensor(2, cfg, seed=7)
        egos, objs = [], []
        for _ in range(4000):
            o = s.observe(v, 1, None)
            egos.append(o.ego[:2])
            objs.append(o.objects[o.truth_ids.index("T")])
        egos, objs = np.array(egos), np.array(objs)
        assert np.std(egos[:, 0]) == pytest.approx(sigma, rel=0.06)
        assert np.std(egos[:, 1]) == pytest.approx(sigma, rel=0.06)
        assert np.mean(egos[:, 0]) == pytest.approx(30.0, abs=4 * sigma / math.sqrt(4000))
        assert np.std(objs[:, 0]) == pytest.approx(0.3, rel=0.06)
        assert np.std(objs[:, 2]) == pytest.approx(0.5, rel=0.06)
        assert np.std(objs[:, 4]) == pytest.approx(0.1, rel=0.06)
        assert o.ego[8] == sigma and o.ego_std["x_std"] == sigma


def test_bias_and_objects_follow_ego_error():
    v = scene()
    cfg = noiseless(loc_bias_x=1.5, loc_bias_y=-0.5)
    o = VirtualSensor(2, cfg, seed=0).observe(v, 1, None)
    assert o.ego[:2] == pytest.approx([31.5, 29.5])
    k = o.truth_ids.index("T")
    # measured relative to itself, reported through the believed pose: shifted by the bias
    assert o.objects[k, :2] == pytest.approx([31.5, -0.5])


def test_detection_probability_and_false_positives():
    v = scene()
    s = VirtualSensor(2, SensorConfig(p_detect=0.7, fp_rate=2.0), seed=3)
    hits, fps = 0, []
    for _ in range(3000):
        o = s.observe(v, 1, None)
        hits += "T" in o.truth_ids
        fp = [i for i, t in enumerate(o.truth_ids) if t == ""]
        fps.append(len(fp))
        if fp:
            assert np.all(o.object_ids[fp] >= FP_ID_BASE) and np.all(o.object_ids[fp] <= 65535)
            d = np.hypot(o.objects[fp, 0] - 30.0, o.objects[fp, 1] - 30.0)
            assert np.all(d <= 50.0 + 1e-9)
    assert hits / 3000 == pytest.approx(0.7, abs=0.03)
    assert np.mean(fps) == pytest.approx(2.0, abs=0.1)
    assert np.var(fps) == pytest.approx(2.0, rel=0.15)


def test_determinism_per_station_seed():
    v = scene()
    cfg = SensorConfig(loc_std=1.0, fp_rate=1.0, p_detect=0.8)
    run = lambda sid, seed: [VirtualSensor(sid, cfg, seed=seed).observe(v, 1, None) for _ in range(1)]  # noqa: E731
    a1 = [VirtualSensor(2, cfg, seed=11) for _ in range(2)]
    o1 = [a1[0].observe(v, 1, None) for _ in range(20)]
    o2 = [a1[1].observe(v, 1, None) for _ in range(20)]
    for x, y in zip(o1, o2):
        assert np.array_equal(x.objects, y.objects) and np.array_equal(x.ego, y.ego)
        assert np.array_equal(x.object_ids, y.object_ids)
    other = VirtualSensor(3, cfg, seed=11).observe(v, 1, None)
    assert not np.array_equal(other.ego, o1[0].ego)
    assert run(2, 12)[0].ego[0] != o1[0].ego[0]


def test_truth_grid_rasterizes_footprints():
    spec = GridSpec(origin_x=-10.0, origin_y=-10.0, resolution=0.5, width=40, height=40)
    v = make_vehicles([dict(id="a", x=0.0, y=0.0, yaw=0.0, length=4.0, width=2.0)])
    g = truth_grid(v, spec)
    assert g.shape == (40, 40) and g.dtype == np.uint8
    assert int(g.sum()) == 32  # 4 m x 2 m at 0.5 m cells: cell centres inside the box
    r, c = np.nonzero(g)
    xs, ys = spec.cell_centre(r, c)
    assert np.all(np.abs(xs) <= 2.0 + 0.25) and np.all(np.abs(ys) <= 1.0 + 0.25)
    # rotated 90 degrees: rows and columns swap
    v["yaw"] = math.pi / 2
    r2, c2 = np.nonzero(truth_grid(v, spec))
    assert (r2.max() - r2.min()) > (c2.max() - c2.min())
    # the same cell rule as the fusion core
    from cp_schemas.geometry.boxes import rasterize_boxes

    assert np.array_equal(
        truth_grid(v, spec).astype(bool), rasterize_boxes(spec, np.array([[0.0, 0.0, math.pi / 2, 4.0, 2.0]]))
    )
    og = occluder_grid([BUILDING - 12.0], spec)  # x -2..8, y -17..-7: rows 0..5 of this grid
    assert og[spec.world_to_cell(3.0, -8.0)] == 1 and og[spec.world_to_cell(-5.0, -8.0)] == 0


def test_scene_kernel_matches_reference_kernel():
    """The per-step SensorScene path used by observe() equals the plain visible_fraction."""
    from sim_bridge.world.sensors import SensorScene, _visible_in_scene

    rng = np.random.default_rng(2)
    n = 40
    v = make_vehicles(
        [
            dict(id=f"v{i}", x=x, y=y, yaw=a)
            for i, (x, y, a) in enumerate(zip(rng.uniform(-40, 40, n), rng.uniform(-40, 40, n), rng.uniform(-3, 3, n)))
        ]
    )
    occ = Occluders([BUILDING, BUILDING * 0.5 - 20.0])
    scene = SensorScene(v)
    for ego in range(5):
        others = np.array([i for i in range(n) if i != ego])
        for fov in (360.0, 120.0):
            ref = visible_fraction(
                (v["x"][ego], v["y"][ego]),
                v["yaw"][ego],
                fov,
                30.0,
                v[others],
                v[others],
                occ.edges,
                np.arange(len(others)),
            )
            fast = _visible_in_scene(
                scene, v["x"][ego], v["y"][ego], v["yaw"][ego], fov, 30.0, others, others, occ.edges
            )
            assert np.allclose(ref, fast)


def test_correlated_localization_noise():
    v = scene()
    s = VirtualSensor(2, SensorConfig(loc_std=1.5, loc_tau_s=0.5), seed=4)
    xs = np.array([s.observe(v, 1, None, time_ns=k * 100_000_000).ego[0] - 30.0 for k in range(10000)])
    assert np.std(xs) == pytest.approx(1.5, rel=0.1)
    lag1 = np.corrcoef(xs[:-1], xs[1:])[0, 1]
    assert lag1 == pytest.approx(math.exp(-0.1 / 0.5), abs=0.02)
