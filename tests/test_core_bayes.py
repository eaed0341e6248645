"""Bayesian fusion: prior kept outside FoV, agreement raises certainty, order invariance."""

import math

import numpy as np
import pytest

from cp_fusion_server.core import (
    VISIBLE_FREE,
    VISIBLE_OCCUPIED,
    AgentInput,
    FusionCore,
    GridSpec,
    Sensor,
    SensorModel,
    compute_view,
    fuse_logodds,
    logodds_to_prob,
)
from cp_fusion_server.presets import paper_config

SPEC = GridSpec.from_region(-40, -40, 40, 40, 0.5)


def _agent(sid, x, y, objects=(), rng=20.0, t_ns=0, **kw):
    obj = np.array([[o[0], o[1], 0.0, 0.0, o[2] if len(o) > 2 else 0.0, 4.0, 2.0, 1.0] for o in objects]).reshape(-1, 8)
    return AgentInput(
        station_id=sid,
        t_ns=t_ns,
        x=x,
        y=y,
        yaw=0.0,
        pos_std=0.05,
        yaw_std=0.005,
        sensors=[(2 * math.pi, rng, 0.0, 0.0, 0.0)],
        objects=obj,
        **kw,
    )


def _core(**kw):
    return FusionCore(paper_config(grid=SPEC, seed=1, ego_footprint_occupied=False, **kw))


def test_empty_scene_stays_exactly_half_outside_every_fov():
    out = _core().step(0, [_agent(1, -20.0, 0.0), _agent(2, 20.0, 0.0)])
    outside = ~out.joint_fov
    assert outside.sum() > 0
    assert np.all(out.probability[outside] == np.float32(0.5))
    assert np.all(out.logodds[outside] == 0.0)
    m = SensorModel()
    inside = out.probability[out.joint_fov]
    assert inside.max() < 0.5
    # one agent's free label gives exactly the one-step Bayes posterior
    expect = m.p_m0_given_a1 / (m.p_m0_given_a1 + m.p_m0_given_a0)
    assert inside.max() == pytest.approx(expect, rel=1e-6)


def test_empty_scene_has_no_flags_and_no_fov_is_all_uncertain():
    out = _core().step(0, [])
    assert out.uncertain_fraction == 1.0 and np.all(out.probability == 0.5)


def test_two_agreeing_agents_raise_certainty():
    one = _core().step(0, [_agent(1, -5.0, 0.0, [(5.1, 0.1)])])
    two = _core().step(0, [_agent(1, -5.0, 0.0, [(5.1, 0.1)]), _agent(2, 5.0, 10.0, [(5.1, 0.1)])])
    r, c = SPEC.world_to_cell(5.1, 0.1)
    p1, p2 = one.probability[r, c], two.probability[r, c]
    m = SensorModel()
    assert p1 == pytest.approx(1 / (1 + math.exp(-m.l_occ)), rel=1e-6)
    assert p2 == pytest.approx(1 / (1 + math.exp(-2 * m.l_occ)), rel=1e-6)
    assert p2 > p1
    rf, cf = SPEC.world_to_cell(0.0, 5.0)  # free for both
    assert two.probability[rf, cf] < one.probability[rf, cf] < 0.5
    assert two.uncertain_fraction_in_fov <= one.uncertain_fraction_in_fov + 1e-9


def test_cells_outside_an_agent_fov_keep_the_prior_exactly():
    v = compute_view(SPEC, 1, np.array([0.0, 0.0, 0.0]), [Sensor(math.pi / 3, 10.0)], np.zeros((0, 5)))
    prior = np.random.default_rng(0).normal(0, 1, SPEC.shape)
    lo = fuse_logodds(SPEC, [v], [SensorModel()], prior)
    lab = v.full_labels(SPEC)
    assert np.array_equal(lo[lab == 0], prior[lab == 0])
    assert np.all(lo[lab == VISIBLE_FREE] < prior[lab == VISIBLE_FREE])


def test_fusion_is_order_invariant_bit_for_bit_with_mixed_sensor_models():
    rng = np.random.default_rng(5)
    views, models = [], []
    for k in range(7):
        x, y = rng.uniform(-30, 30, 2)
        objs = np.column_stack([rng.uniform(-35, 35, (6, 2)), rng.uniform(-3, 3, 6), np.full(6, 4.0), np.full(6, 2.0)])
        views.append(
            compute_view(SPEC, k, np.array([x, y, 0.0]), [Sensor(2 * math.pi, 25.0)], objs, ego_size=(4.0, 2.0))
        )
        models.append(SensorModel(p_m1_given_a1=0.7 + 0.04 * k, p_m1_given_a0=0.05 + 0.02 * (k % 3)))
    ref = fuse_logodds(SPEC, views, models)
    for _ in range(5):
        perm = rng.permutation(len(views))
        lo = fuse_logodds(SPEC, [views[i] for i in perm], [models[i] for i in perm])
        assert np.array_equal(lo, ref)
    # and the recursion in probability space (the paper's equations) gives the same to 1e-12
    p = np.full(SPEC.shape, 0.5)
    for v, m in zip(views, models):
        lab = v.full_labels(SPEC)
        like1 = np.where(lab == VISIBLE_OCCUPIED, m.p_m1_given_a1, np.where(lab == VISIBLE_FREE, m.p_m0_given_a1, 1.0))
        like0 = np.where(lab == VISIBLE_OCCUPIED, m.p_m1_given_a0, np.where(lab == VISIBLE_FREE, m.p_m0_given_a0, 1.0))
        p = like1 * p / (like1 * p + like0 * (1 - p))
    assert np.max(np.abs(p - 1 / (1 + np.exp(-ref)))) < 1e-12


def test_sensor_model_softening_goes_to_no_information():
    m = SensorModel(p_m1_given_a1=0.95, p_m1_given_a0=0.02)
    assert m.softened(1.0) == m
    z = m.softened(0.0)
    assert z.l_occ == 0.0 and z.l_free == 0.0
    half = m.softened(0.5)
    assert 0 < half.l_occ < m.l_occ and m.l_free < half.l_free < 0
    with pytest.raises(ValueError):
        SensorModel(p_m1_given_a1=0.1, p_m1_given_a0=0.9)


def test_per_station_sensor_model_override_is_used():
    strong = SensorModel(p_m1_given_a1=0.99, p_m1_given_a0=0.01)
    out = _core(sensor_models={2: strong}).step(0, [_agent(2, 0.0, 0.0, [(8.1, 0.1)])])
    r, c = SPEC.world_to_cell(8.1, 0.1)
    assert out.probability[r, c] == pytest.approx(0.99, rel=1e-6)
    assert logodds_to_prob(np.array([0.0]))[0] == np.float32(0.5)


def test_table_lookup_fast_path_is_bit_identical_to_the_arithmetic_path():
    from cp_bench.scenes import synthetic_scene
    from cp_fusion_server.core import uncertain_mask

    spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=300, height=300)
    out = FusionCore(paper_config(grid=spec, seed=4)).step(0, synthetic_scene(spec, 5, seed=4))
    lo = fuse_logodds(spec, out.views, [SensorModel()] * len(out.views))
    assert np.array_equal(out.logodds, lo)
    assert np.array_equal(out.probability, logodds_to_prob(lo))
    assert np.array_equal(out.uncertain, uncertain_mask(lo, 0.1))
