"""Cross-agent box consensus (core.consensus) and its place in the fusion core."""

from __future__ import annotations

import numpy as np
import pytest

from cp_fusion_server.config import ServerConfig
from cp_fusion_server.core import AgentInput, FusionCore
from cp_fusion_server.core.consensus import ConsensusConfig, consensus_positions
from cp_fusion_server.presets import paper_config
from cp_fusion_server.server_args import build_parser, config_from_args
from cp_schemas.geometry.grid import GridSpec


def _box(x: float, y: float) -> list[float]:
    return [x, y, 0.0, 0.0, 0.0, 4.5, 1.8, 1.0]


def test_two_agents_boxes_of_one_vehicle_move_to_their_inverse_variance_centre():
    objs = np.array([_box(10.0, 0.0), _box(11.0, 0.0)])
    owner = np.array([0, 1])
    selves = np.array([[0.0, 0.0], [0.0, 20.0]])
    cfg = ConsensusConfig(object_std_m=0.0, with_self=False)
    out, sxy, sig = consensus_positions(objs, owner, selves, np.array([1.0, 0.5]), cfg)
    # weights 1/1 and 1/0.25: the centre is 4/5 of the way to the surer agent's box
    assert out[:, 0] == pytest.approx([10.8, 10.8]) and np.all(out[:, 1] == 0.0)
    assert np.array_equal(sxy, selves) and sig == pytest.approx([1.0, 0.5])
    assert np.array_equal(out[:, 2:], objs[:, 2:])  # velocity, heading, size and confidence are the agent's own


def test_boxes_beyond_the_gate_of_one_agent_or_chained_stay_where_they_are():
    cfg = ConsensusConfig(gate_m=2.0, with_self=False)
    far = np.array([_box(0.0, 0.0), _box(2.5, 0.0)])
    out, _s, _g = consensus_positions(far, np.array([0, 1]), np.zeros((2, 2)), np.ones(2), cfg)
    assert np.array_equal(out, far)
    same = np.array([_box(0.0, 0.0), _box(1.0, 0.0)])  # one agent's two boxes are two vehicles
    out, _s, _g = consensus_positions(same, np.array([0, 0]), np.zeros((2, 2)), np.ones(2), cfg)
    assert np.array_equal(out, same)
    # a chain a0 - b - a1 (b's box between two of a's): b is nearest to one of a's boxes only,
    # so exactly one pair moves, never a group holding two boxes of agent a
    chain = np.array([_box(0.0, 0.0), _box(1.8, 0.0), _box(1.0, 0.0)])
    out, _s, _g = consensus_positions(chain, np.array([0, 0, 1]), np.zeros((2, 2)), np.ones(2), cfg)
    assert out[0, 0] == 0.0 and out[1, 0] == pytest.approx(1.4) and out[2, 0] == pytest.approx(1.4)


def test_move_agents_moves_an_agent_and_its_boxes_to_the_others_view_of_it():
    # agent 0 at (0, 0) sees a car at (10, 0); agent 1 sees agent 0 at (1, 0) and the car at (11, 0)
    objs = np.array([_box(10.0, 0.0), _box(1.0, 0.0), _box(11.0, 0.0)])
    owner = np.array([0, 1, 1])
    selves = np.array([[0.0, 0.0], [30.0, 0.0]])
    cfg = ConsensusConfig(object_std_m=0.0, move_agents=True)
    out, sxy, sig = consensus_positions(objs, owner, selves, np.array([1.0, 1.0]), cfg)
    assert sxy[0] == pytest.approx([0.5, 0.0]) and sxy[1] == pytest.approx([30.0, 0.0])
    assert sig[0] == pytest.approx(np.sqrt(0.5)) and sig[1] == pytest.approx(1.0)
    # agent 0's car box moved with it (to 10.5), then met agent 1's box (11); agent 0 is now the
    # surer one (variance ½ against 1)
    assert out[0, 0] == pytest.approx(out[2, 0]) and out[0, 0] == pytest.approx((10.5 * 2 + 11.0) / 3)
    boxes_only = cfg.model_copy(update={"move_agents": False})
    plain, sxy0, _ = consensus_positions(objs, owner, selves, np.array([1.0, 1.0]), boxes_only)
    assert np.array_equal(sxy0, selves) and plain[0, 0] == pytest.approx(10.5)


def _agents() -> list[AgentInput]:
    """Two agents that place the same parked car 1 m apart (each through its own pose error)."""
    sensors = [(2 * np.pi, 30.0, 0.0, 0.0, 0.0)]
    a = AgentInput(1, 0, x=0.0, y=-8.0, yaw=0.0, pos_std=0.5, sensors=sensors, objects=np.array([_box(10.0, 0.0)]))
    b = AgentInput(2, 0, x=20.0, y=8.0, yaw=np.pi, pos_std=0.5, sensors=sensors, objects=np.array([_box(11.0, 0.0)]))
    return [a, b]


def test_the_core_fuses_one_box_where_agents_disagree_and_the_option_is_recorded():
    spec = GridSpec(-20.0, -20.0, 0.5, 80, 120)
    occ = {}
    for name, cons in (("off", None), ("boxes", ConsensusConfig())):
        core = FusionCore(paper_config(grid=spec, object_consensus=cons, seed=1))
        out = core.step(0, _agents())
        occ[name] = out.probability > 0.5
    # the two copies' union (off) is longer than the one consensus box
    assert occ["off"].sum() > occ["boxes"].sum() > 0
    argv = ["--no-fusion.object-consensus.move-agents", "--fusion.particles.count", "512"]
    cfg = config_from_args(build_parser().parse_args(argv))
    fc = cfg.fusion_config()
    assert fc.object_consensus == ConsensusConfig(move_agents=False) and fc.particles.count == 512
    back = ServerConfig.model_validate_json(cfg.recorded_json())
    assert back.fusion_config() == fc


def _dense_links(px, py, owner, gate):
    """The all-pairs definition (the first form of the stage): N×N distances, nearest per owner."""
    n = len(px)
    d = np.hypot(px[:, None] - px[None, :], py[:, None] - py[None, :])
    d[owner[:, None] == owner[None, :]] = np.inf
    nearest = np.zeros((n, n), dtype=bool)
    for o in np.unique(owner):
        cols = np.flatnonzero(owner == o)
        nearest[np.arange(n), cols[np.argmin(d[:, cols], axis=1)]] = True
    links = nearest & nearest.T & (d <= gate)
    return {(int(a), int(b)) for a, b in zip(*np.nonzero(links)) if a < b}


@pytest.mark.parametrize("seed", range(6))
def test_near_pair_links_equal_the_all_pairs_definition_ties_included(seed):
    from cp_fusion_server.core.consensus import _groups, mutual_links

    rng = np.random.default_rng(seed)
    n = 400
    # half on a 0.5 m lattice (exact distance ties), half continuous; 12 owners; gate 2 m
    px = np.concatenate([rng.integers(0, 40, n // 2) * 0.5, rng.uniform(-5, 25, n // 2)])
    py = np.concatenate([rng.integers(0, 40, n // 2) * 0.5, rng.uniform(-5, 25, n // 2)])
    owner = rng.integers(0, 12, n)
    a, b = mutual_links(px, py, owner, 2.0)
    assert {(int(x), int(y)) for x, y in zip(a, b)} == _dense_links(px, py, owner, 2.0)
    assert len(a) > 20
    lab = _groups((a, b), n)
    # every link joins one component, labelled by its smallest index
    assert np.all(lab[a] == lab[b])
    for g in np.unique(lab):
        assert g == np.flatnonzero(lab == g).min()
