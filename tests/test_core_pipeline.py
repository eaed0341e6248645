"""FusionCore end to end: determinism, tracking modes, latency compensation, trust weighting."""

import math

import numpy as np
import pytest

from cp_bench.scenes import synthetic_scene
from cp_fusion_server.core import (
    VISIBLE_OCCUPIED,
    AgentInput,
    FusionCore,
    GridSpec,
    Tracker,
    velocity_cells,
)
from cp_fusion_server.presets import paper_config

SPEC = GridSpec.from_region(-40, -40, 40, 40, 0.5)


def _agent(sid, x, y, objects=(), t_ns=0, vx=0.0, **kw):
    obj = np.array([list(o) for o in objects]).reshape(-1, 8)
    return AgentInput(
        station_id=sid,
        t_ns=t_ns,
        x=x,
        y=y,
        yaw=0.0,
        vx=vx,
        pos_std=0.05,
        yaw_std=0.002,
        sensors=[(2 * math.pi, 25.0, 0.0, 0.0, 0.0)],
        objects=obj,
        **kw,
    )


def test_same_seed_same_output_and_labels_shape():
    spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=250, height=250)
    agents = synthetic_scene(spec, 4, seed=2)
    outs = [FusionCore(paper_config(grid=spec, seed=9)).step(0, agents) for _ in range(2)]
    assert np.array_equal(outs[0].probability, outs[1].probability)
    assert np.array_equal(outs[0].poses, outs[1].poses)
    assert outs[0].probability.dtype == np.float32
    assert outs[0].labels.shape == (4, 250, 250) and outs[0].labels.dtype == np.uint8
    assert set(outs[0].timing) >= {"localize", "fov", "fuse", "track", "reliability", "total"}
    assert [r.station_id for r in outs[0].reports] == outs[0].station_ids == [1, 2, 3, 4]


def test_tracker_predict_moves_a_blob_by_v_dt_and_decays():
    spec = GridSpec.from_region(-20, -20, 20, 20, 0.5)
    tr = Tracker(spec, "predict", tau_s=1.0)
    post = np.zeros(spec.shape)
    blob = np.array([[0.1, 0.1, 5.0, 0.0, 0.0, 4.0, 2.0, 1.0]])  # moving +x at 5 m/s
    r, c, _, _ = velocity_cells(spec, blob, 0.0)
    post[r, c] = 3.0
    tr.commit(0, post)
    moved = blob.copy()
    moved[0, 0] += 5.0 * 0.4  # 0.4 s later the object is 2 m further
    prior = tr.prior(400_000_000, velocity_cells(spec, moved, 0.4))
    decay = math.exp(-0.4)
    rn, cn = spec.world_to_cell(2.1 + 1.5, 0.1)  # inside the new footprint, outside the old
    assert prior[rn, cn] == pytest.approx(3.0 * decay, rel=1e-6)
    ro, co = spec.world_to_cell(0.1 - 1.5, 0.1)  # old footprint, now vacated
    assert prior[ro, co] == pytest.approx(0.0, abs=1e-9)
    # centroid moved by v·dt
    ys, xs = np.nonzero(prior > 1.0)
    assert (xs.mean() - c.mean()) * 0.5 == pytest.approx(2.0, abs=0.26)
    # a static cell only decays
    post2 = np.zeros(spec.shape)
    post2[5, 5] = 2.0
    tr.commit(0, post2)
    assert tr.prior(500_000_000)[5, 5] == pytest.approx(2.0 * math.exp(-0.5))


def test_predict_mode_keeps_memory_reset_mode_forgets():
    agents = [_agent(1, 0.1, 0.1, [(10.1, 0.1, 0.0, 0.0, 0.0, 4.0, 2.0, 1.0)])]
    r, c = SPEC.world_to_cell(10.1, 0.1)
    for mode, expect_memory in (("reset", False), ("predict", True)):
        core = FusionCore(paper_config(grid=SPEC, tracking_mode=mode, tracking_tau_s=0.5))
        p1 = core.step(0, agents).probability[r, c]
        p_empty = core.step(200_000_000, []).probability[r, c]
        if expect_memory:
            assert 0.5 < p_empty < p1
        else:
            assert p_empty == np.float32(0.5)
    core = FusionCore(paper_config(grid=SPEC, tracking_mode="predict"))
    p1 = core.step(0, agents).probability[r, c]
    later = [_agent(1, 0.1, 0.1, [(10.1, 0.1, 0.0, 0.0, 0.0, 4.0, 2.0, 1.0)], t_ns=100_000_000)]
    p2 = core.step(100_000_000, later).probability[r, c]
    assert p2 > p1  # the repeated observation accumulates on the prediction


def test_latency_compensation_places_a_200ms_old_object_where_it_is_now():
    obj = (0.1, 10.1, 10.0, 0.0, 0.0, 4.0, 2.0, 1.0)  # 10 m/s along +x
    msg = _agent(1, -10.1, 0.1, [obj], t_ns=0)
    t_fuse = 200_000_000
    for comp, centre_x in ((False, 0.1), (True, 2.1)):
        out = FusionCore(paper_config(grid=SPEC, latency_compensation=comp, ego_footprint_occupied=False)).step(
            t_fuse, [msg]
        )
        lab = out.views[0].full_labels(SPEC)
        ys, xs = np.nonzero(lab == VISIBLE_OCCUPIED)
        assert SPEC.cell_centre(0, xs)[0].mean() == pytest.approx(centre_x, abs=0.15)
    # the ego moves too (10 m/s for 0.2 s)
    moving = _agent(1, -10.1, 0.1, [], t_ns=0, vx=10.0)
    out = FusionCore(paper_config(grid=SPEC, latency_compensation=True)).step(t_fuse, [moving])
    assert out.poses[0, 0] == pytest.approx(-8.1, abs=0.05)


def test_trust_weighting_reduces_a_contradicting_agent_influence():
    ghost = (0.1, 8.1, 0.0, 0.0, 0.0, 4.0, 2.0, 1.0)
    agents = [_agent(1, -10.1, 0.1, [ghost]), _agent(2, 10.1, 0.1), _agent(3, 0.1, 20.1)]
    r, c = SPEC.world_to_cell(0.1, 8.1)
    plain = FusionCore(paper_config(grid=SPEC, ego_footprint_occupied=False)).step(0, agents)
    trusted = FusionCore(paper_config(grid=SPEC, ego_footprint_occupied=False, trust_weighting=True)).step(0, agents)
    assert trusted.probability[r, c] < plain.probability[r, c]
    w = {rep.station_id: rep.trust_weight for rep in trusted.reports}
    assert w[1] < 0.1 and w[2] > 0.5 and w[3] > 0.5
    assert all(rep.trust_weight == 1.0 for rep in plain.reports)
    assert "trust weight" in trusted.report_for(1).describe()


def test_duplicate_station_keeps_the_freshest_report():
    old = _agent(1, 0.1, 0.1, t_ns=0)
    new = _agent(1, 5.1, 0.1, t_ns=50_000_000)
    out = FusionCore(paper_config(grid=SPEC)).step(100_000_000, [new, old])
    assert out.station_ids == [1] and out.poses[0, 0] == pytest.approx(5.1, abs=0.05)


def test_reset_forgets_the_run_but_keeps_a_subclass_parameter():
    class Tuned(FusionCore):
        def __init__(self, config, static_occluders=None, gain: float = 1.0) -> None:
            super().__init__(config, static_occluders)
            self.gain = gain

    spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=250, height=250)
    cfg = paper_config(grid=spec, seed=9, tracking_mode="predict")
    agents = synthetic_scene(spec, 3, seed=2)
    fresh = FusionCore(cfg).step(0, agents)
    core = Tuned(cfg, gain=0.25)
    core.step(0, agents)
    core.step(500_000_000, agents)  # particle filters and tracked grid now hold state
    core.reset()
    assert core.gain == 0.25 and core.bank.agents == []
    again = core.step(0, agents)
    assert np.array_equal(again.probability, fresh.probability)
    assert np.array_equal(again.poses, fresh.poses)
