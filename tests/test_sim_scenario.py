"""The shipped roundabout in real SUMO: loads, six connected vehicles appear and move,
occluders are read and genuinely limit an ego-only view, runs are deterministic."""

import numpy as np
import pytest

from sim_bridge.world.sensors import SensorConfig, VirtualSensor
from sim_bridge.world.sumo_world import SumoWorld, parse_connected, scenario_sumocfg
from sim_bridge.world.truth import roundabout_grid_spec, truth_grid

CFG = scenario_sumocfg("roundabout")


def run(seed, steps, connected="type:connected"):
    with SumoWorld(CFG, seed=seed, connected=connected) as w:
        frames = [w.step().copy() for _ in range(steps)]
        return frames, w.stations, len(w.occluders)


@pytest.fixture(scope="module")
def roundabout():
    """60 s of the roundabout, with six sensors, recorded once for the module."""
    out = {"frames": [], "obs": []}
    with SumoWorld(CFG, seed=5) as w:
        out["occluders"] = w.occluders
        sensors = {}
        for k in range(600):
            v = w.step().copy()
            out["frames"].append(v)
            if k % 10 == 9:
                obs = {}
                for i in w.connected_indices():
                    sid = int(v["station_id"][i])
                    s = sensors.setdefault(sid, VirtualSensor(sid, SensorConfig(), seed=5))
                    obs[sid] = s.observe(v, i, w.occluders, w.time_ns)
                out["obs"].append((v, obs))
        out["stations"] = w.stations
        out["step_length"] = w.step_length
    return out


def test_occluders_read_from_polygons(roundabout):
    occ = roundabout["occluders"]
    assert sorted(occ.ids) == ["building_NE", "building_NW", "building_SE", "building_SW", "island"]
    assert occ.edges.shape[1] == 4 and len(occ.edges) >= 5 * 4
    ne = occ.polygons[occ.ids.index("building_NE")]
    assert ne[:, 0].min() == pytest.approx(10.0) and ne[:, 1].max() == pytest.approx(90.0)


def test_six_connected_vehicles_appear_and_move(roundabout):
    frames = roundabout["frames"]
    assert roundabout["stations"] == {f"cv{i}": i for i in range(1, 7)}
    at10 = frames[99]
    assert sorted(at10["id"][at10["connected"]]) == [f"cv{i}" for i in range(1, 7)]
    last = frames[-1]
    assert sorted(last["id"][last["connected"]]) == [f"cv{i}" for i in range(1, 7)]
    for cid in ("cv1", "cv4", "cv6"):
        a = at10[at10["id"] == cid][0]
        b = last[last["id"] == cid][0]
        assert np.hypot(b["x"] - a["x"], b["y"] - a["y"]) > 20.0
    # background traffic too
    assert (~last["connected"]).sum() >= 5
    # sane kinematics: velocity agrees with the position change
    f0, f1 = frames[300], frames[301]
    common = np.intersect1d(f0["id"], f1["id"])
    for vid in common[:10]:
        a, b = f0[f0["id"] == vid][0], f1[f1["id"] == vid][0]
        if b["speed"] > 3 and abs(b["yaw_rate"]) < 0.05:
            step_v = np.hypot(b["x"] - a["x"], b["y"] - a["y"]) / roundabout["step_length"]
            assert step_v == pytest.approx(b["speed"], abs=0.6)


def test_ego_view_is_limited_and_cp_helps(roundabout):
    """Summed over the run: each agent alone sees a part of the vehicles in its range; the
    six together see clearly more."""
    ego_share, union_share = [], []
    for v, obs in roundabout["obs"]:
        if len(obs) < 6:
            continue
        in_roi = np.hypot(v["x"], v["y"]) < 60
        roi_ids = set(v["id"][in_roi])
        if len(roi_ids) < 5:
            continue
        seen = [set(o.truth_ids) - {""} for o in obs.values()]
        seen_any = set().union(*seen) | set(v["id"][v["connected"]])
        ego_share += [len((s | {o.vehicle_id}) & roi_ids) / len(roi_ids) for s, o in zip(seen, obs.values())]
        union_share.append(len(seen_any & roi_ids) / len(roi_ids))
    assert len(union_share) > 10
    assert np.mean(ego_share) < 0.75
    assert np.mean(union_share) > np.mean(ego_share) + 0.15


def test_truth_grid_on_roundabout(roundabout):
    v = roundabout["frames"][-1]
    g = truth_grid(v, roundabout_grid_spec(0.5))
    inside = (np.abs(v["x"]) < 98) & (np.abs(v["y"]) < 98)
    assert g.sum() > 20 * inside.sum()  # a car covers ~32 cells at 0.5 m


def test_deterministic_under_seed():
    a, sa, _ = run(9, 300)
    b, sb, _ = run(9, 300)
    assert sa == sb
    for x, y in zip(a[::50], b[::50]):
        assert np.array_equal(x, y)
    c, _, _ = run(10, 300)
    assert any(len(x) != len(y) or not np.array_equal(x, y) for x, y in zip(a, c))


def test_connected_selection_by_ids_and_count():
    _, st, _ = run(1, 30, connected="ids:cv3,cv1")
    assert st == {"cv3": 1, "cv1": 2}
    f1, s1, _ = run(4, 400, connected="count:3")
    f2, s2, _ = run(4, 400, connected="count:3")
    assert s1 == s2 and len(s1) == 3
    assert f1[-1]["connected"].sum() <= 3
    with pytest.raises(ValueError):
        parse_connected("some:thing")


def test_some_vehicle_hidden_from_one_agent_is_seen_by_another(roundabout):
    """The scenario produces the case the CP demo relies on: within A's range, hidden from A
    (by a building, the island or a vehicle), reported by B."""
    cases = 0
    for v, obs in roundabout["obs"]:
        pos = {str(r["id"]): (r["x"], r["y"]) for r in v}
        seen = {sid: set(o.truth_ids) - {""} for sid, o in obs.items()}
        for a, oa in obs.items():
            ax, ay = oa.ego_true[:2]
            for vid, (x, y) in pos.items():
                if vid == oa.vehicle_id or vid in seen[a] or np.hypot(x - ax, y - ay) > 40:
                    continue
                if any(vid in seen[b] for b in obs if b != a):
                    cases += 1
    assert cases > 20


def test_truth_message_roundtrip(roundabout):
    from sim_bridge.world import wire
    from sim_bridge.world.truth import vehicles_from_truth

    v = roundabout["frames"][-1]
    msg = wire.ground_truth(v, 60_000_000_000, 600, wire.occluder_models(roundabout["occluders"]))
    back = vehicles_from_truth(msg)
    spec = roundabout_grid_spec(0.5)
    assert np.array_equal(truth_grid(back, spec), truth_grid(v, spec))
    assert len(msg.occluders) == 5 and all(len(o.points) >= 5 for o in msg.occluders)


def test_occluders_from_files_match_libsumo(roundabout):
    from sim_bridge.world.occluders import occluders_from_sumocfg

    occ = occluders_from_sumocfg(CFG)
    live = roundabout["occluders"]
    assert occ.ids == live.ids
    for a, b in zip(occ.polygons, live.polygons):
        assert np.allclose(a, b)
    assert occluders_from_sumocfg(CFG, types=("building",)).ids == [i for i in live.ids if i != "island"]
