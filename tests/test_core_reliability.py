"""Reliability checks (paper §III-C) on scenes with known answers."""

import math

import numpy as np
import pytest

from cp_fusion_server.core import AgentInput, FusionCore, GridSpec, rasterize_boxes
from cp_fusion_server.presets import paper_config

SPEC = GridSpec.from_region(-40, -40, 40, 40, 0.5)
GHOST = (0.1, 8.1)  # 4 m x 2 m box, edges 0.15 m from cell centres


def _agent(sid, x, y, objects=(), rng=25.0, pos_std=0.05, **kw):
    obj = np.array([[o[0], o[1], 0.0, 0.0, 0.0, *(o[2:] or (4.0, 2.0)), 1.0] for o in objects]).reshape(-1, 8)
    return AgentInput(
        station_id=sid,
        t_ns=0,
        x=x,
        y=y,
        yaw=0.0,
        pos_std=pos_std,
        yaw_std=0.002,
        sensors=[(2 * math.pi, rng, 0.0, 0.0, 0.0)],
        objects=obj,
        **kw,
    )


def _core(static=None, **kw):
    kw.setdefault("ego_footprint_occupied", False)
    return FusionCore(paper_config(grid=SPEC, seed=0, **kw), static_occluders=static)


def _ghost_cells():
    return int(rasterize_boxes(SPEC, np.array([[GHOST[0], GHOST[1], 0.0, 4.0, 2.0]])).sum())


def test_two_disagreeing_agents_trigger_check_2_2_one_vs_one():
    out = _core().step(0, [_agent(1, -10.1, 0.1, [GHOST]), _agent(2, 10.1, 0.1)])
    n = _ghost_cells()
    a, b = out.report_for(1), out.report_for(2)
    assert a.check22_cells == n and a.check22_one_vs_one == n and a.check22_one_vs_more == 0
    assert a.check22_against == {2: n}
    assert b.check22_cells == n and b.check22_against == {1: n}
    assert a.tied_cells == n and a.outvoted_cells == 0  # 1 vs 1 cannot say who is right
    assert "check 2.2" in a.describe() and "agent 2" in a.describe()


def test_one_agent_against_two_is_one_vs_more_and_outvoted():
    agents = [_agent(1, -10.1, 0.1, [GHOST]), _agent(2, 10.1, 0.1), _agent(3, 0.1, 20.1)]
    out = _core().step(0, agents)
    n = _ghost_cells()
    a, b, c = (out.report_for(i) for i in (1, 2, 3))
    assert a.check22_one_vs_more == n and a.check22_one_vs_one == 0 and a.outvoted_cells == n
    assert a.check22_against == {2: n, 3: n}
    assert b.check22_one_vs_one == n and b.check22_against == {1: n} and b.outvoted_cells == 0
    assert c.check22_one_vs_one == n


def test_agreeing_agents_raise_no_flags():
    out = _core().step(0, [_agent(1, -10.1, 0.1, [GHOST]), _agent(2, 10.1, 0.1, [GHOST])])
    assert all(r.ok for r in out.reports), out.describe()


def test_lying_agent_behind_a_wall_trips_self_contradiction():
    static = np.zeros(SPEC.shape, dtype=bool)
    r, c = SPEC.world_to_cell(5.0, 0.0)
    static[int(r) - 16 : int(r) + 16, int(c) : int(c) + 2] = True  # wall at x≈5, |y| < 8
    liar = _agent(1, 0.1, 0.1, [(12.1, 0.1), (-6.1, 3.1)])  # first object hidden by the wall
    out = _core(static).step(0, [liar])
    rep = out.report_for(1)
    assert rep.self_contradicting_objects == [0]
    assert rep.self_contradiction_cells == int(rasterize_boxes(SPEC, np.array([[12.1, 0.1, 0, 4, 2]])).sum())
    assert "self-contradiction" in rep.describe()
    # the hidden claim is not fused: its cells keep the prior
    rr, cc = SPEC.world_to_cell(12.1, 0.1)
    assert out.probability[rr, cc] == np.float32(0.5)


def test_object_beyond_range_is_self_contradiction_but_range_edge_is_not():
    out = _core().step(0, [_agent(1, 0.1, 0.1, [(30.1, 0.1), (25.1, 0.1)], rng=25.0)])
    assert out.report_for(1).self_contradicting_objects == [0]


def test_check_2_1_agent_not_seen_by_an_agent_that_should_see_it():
    # agent 2 reports agent 1 as an object; agent 1 does not report agent 2
    a1 = _agent(1, -9.9, 0.1, [])
    a2 = _agent(2, 10.1, 0.1, [(-9.9, 0.1, 4.5, 1.8)])
    out = _core(ego_footprint_occupied=True).step(0, [a1, a2])
    r1, r2 = out.report_for(1), out.report_for(2)
    n2 = int(rasterize_boxes(SPEC, np.array([[10.1, 0.1, 0.0, 4.5, 1.8]])).sum())
    assert r2.check21_cells == n2 and r2.check21_one_vs_one == n2 and r2.check21_against == {1: n2}
    assert r1.check21_cells == 0
    assert "check 2.1" in r2.describe()


def test_localization_covariance_threshold():
    out = _core(cov_threshold=0.5).step(0, [_agent(1, 0.0, 0.0, pos_std=3.0), _agent(2, 5.0, 0.0, pos_std=0.05)])
    assert not out.report_for(1).localization_ok and "localization" in out.report_for(1).flags
    assert out.report_for(2).localization_ok
    assert out.report_for(1).pos_sigma == pytest.approx(3.0, rel=0.3)


def test_uncertain_map_marks_unseen_and_conflicting_cells():
    out = _core(uncertainty_band=0.2).step(0, [_agent(1, -10.1, 0.1, [GHOST]), _agent(2, 10.1, 0.1)])
    r, c = SPEC.world_to_cell(*GHOST)
    assert out.uncertain[r, c]  # one says occupied, one free: p = 0.5 exactly
    assert out.probability[r, c] == pytest.approx(0.5, abs=1e-6)
    rf, cf = SPEC.world_to_cell(0.1, -5.1)
    assert not out.uncertain[rf, cf]  # both free
    assert np.all(out.uncertain[~out.joint_fov])
    frac = out.uncertain.mean()
    assert out.uncertain_fraction == pytest.approx(frac)
    assert 0 < out.uncertain_fraction_in_fov < out.uncertain_fraction


def _reference_2_2(spec, views):
    """Check 2.2 the slow, obvious way: full label grids, every pair of agents, every cell."""
    from cp_fusion_server.core import VISIBLE_FREE, VISIBLE_OCCUPIED

    full = np.stack([v.full_labels(spec) for v in views])
    occ, free = full == VISIBLE_OCCUPIED, full == VISIBLE_FREE
    n_o, n_f = occ.sum(0), free.sum(0)
    conflict = (n_o > 0) & (n_f > 0)
    dis = np.where(occ, n_f, np.where(free, n_o, 0)) * conflict
    agree = np.where(occ, n_o, np.where(free, n_f, 0))
    k = len(views)
    against = np.zeros((k, k), dtype=np.int64)
    for i in range(k):
        for j in range(k):
            against[i, j] = np.count_nonzero(conflict & ((occ[i] & free[j]) | (free[i] & occ[j])))
    seen = occ | free
    return {
        "c22": (dis > 0).sum((1, 2)),
        "c11": (dis == 1).sum((1, 2)),
        "c1m": (dis >= 2).sum((1, 2)),
        "outv": (seen & (dis > agree)).sum((1, 2)),
        "tied": (seen & (dis > 0) & (dis == agree)).sum((1, 2)),
        "against": against,
    }


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("ratio", [0.0, 1e12], ids=["pair-expansion", "matrix-product"])
def test_dense_checks_equal_the_pairwise_reference(threads, ratio, monkeypatch):
    """Many agents seeing each other's noisy objects (the dense case): every count and every
    agent-vs-agent table entry equals a brute-force per-cell, per-pair count, on 1 or 2 threads,
    whichever of the two exact table methods runs."""
    from cp_bench.scenes import synthetic_scene
    from cp_fusion_server.core import parallel
    from cp_fusion_server.core import reliability as rel

    monkeypatch.setattr(rel, "DENSE_PRODUCT_RATIO", ratio)

    spec = GridSpec.from_region(0, 0, 30, 30, 0.2)
    agents = synthetic_scene(spec, 12, n_objects=20, sensor_range=15.0, seed=3, noise=0.3)
    parallel.set_threads(threads)
    try:
        out = FusionCore(paper_config(grid=spec, seed=0)).step(0, agents)
    finally:
        parallel.set_threads(None)
    ref = _reference_2_2(spec, out.views)
    ids = [v.station_id for v in out.views]
    assert ref["c22"].sum() > 1000 and (ref["c1m"] > 0).all()  # a dense scene, not a trivial one
    for i, r in enumerate(out.reports):
        assert (r.check22_cells, r.check22_one_vs_one, r.check22_one_vs_more) == (
            ref["c22"][i],
            ref["c11"][i],
            ref["c1m"][i],
        )
        assert (r.outvoted_cells, r.tied_cells) == (ref["outv"][i], ref["tied"][i])
        assert r.check22_against == {ids[j]: int(n) for j, n in enumerate(ref["against"][i]) if n}


def test_threads_do_not_change_the_output():
    from cp_bench.scenes import synthetic_scene
    from cp_fusion_server.core import parallel

    spec = GridSpec.from_region(0, 0, 60, 60, 0.2)
    outs = []
    for threads in (1, 2, 3):
        parallel.set_threads(threads)
        try:
            core = FusionCore(paper_config(grid=spec, seed=1))
            outs.append(
                [core.step(t * 100_000_000, synthetic_scene(spec, 9, seed=2, t_ns=t * 100_000_000)) for t in range(2)]
            )
        finally:
            parallel.set_threads(None)
    for run in outs[1:]:
        for a, b in zip(outs[0], run):
            np.testing.assert_array_equal(a.probability, b.probability)
            assert [r.describe() for r in a.reports] == [r.describe() for r in b.reports]
            assert all(np.array_equal(va.labels, vb.labels) for va, vb in zip(a.views, b.views))
