"""Misbehaviour screening (trust, second design): a detected liar's evidence is removed from
the fused grid, honest agents keep their trust, Sybils cannot erase a car, and every attack of
the library is caught in a short seeded SUMO run (the tuning seed, 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cp_fusion_server import adapters
from cp_fusion_server.config import ServerConfig
from cp_fusion_server.core.pipeline import FusionCore
from cp_fusion_server.core.screening import ScreeningConfig
from cp_schemas import attacks, models

CAR = (6.0, 4.0)


def _cpm(sid: int, k: int, x: float, y: float, objs, fov: float = 360.0, rng: float = 50.0, yaw: float = 0.0):
    return models.CPM(
        header=models.Header(station_id=sid, generation_time_ns=(k + 1) * 10**8, seq=k + 1),
        originating_vehicle=models.OriginatingVehicle(x=x, y=y, yaw=yaw, x_std=0.3, y_std=0.3, yaw_std=0.02),
        sensors=[models.SensorInfo(fov_deg=fov, range_m=rng)],
        objects=[models.PerceivedObject(object_id=i, x=ox, y=oy) for i, (ox, oy) in enumerate(objs)],
    )


def _core(**over) -> FusionCore:
    return FusionCore(ServerConfig(region={"grid_size": 100}, fusion=over).fusion_config())


def _step(core: FusionCore, k: int, msgs: list[models.CPM]):
    return core.step((k + 1) * 10**8, [adapters.agent_input(m, m.sensors) for m in msgs])


def _sybil_round(k: int) -> list[models.CPM]:
    msgs = [_cpm(1, k, 0.0, 0.0, [CAR]), _cpm(2, k, *CAR, [(0.0, 0.0)])]
    for i in range(5):
        a = 2 * math.pi * i / 5
        msgs.append(_cpm(900 + i, k, CAR[0] + 3 * math.cos(a), CAR[1] + 3 * math.sin(a), []))
    return msgs


def test_sybils_round_a_reporting_car_are_excluded_and_the_car_stays():
    scr, plain = _core(screening=ScreeningConfig()), _core(screening=None)
    rc = tuple(int(v) for v in scr.spec.world_to_cell(*CAR))
    for k in range(10):
        out, ref = _step(scr, k, _sybil_round(k)), _step(plain, k, _sybil_round(k))
    assert ref.probability[rc] < 0.3  # without screening the five erase it
    assert out.probability[rc] >= 0.7
    rep = {r.station_id: r for r in out.reports}
    assert all(rep[900 + i].excluded and rep[900 + i].trust_weight == 0.0 for i in range(5))
    assert all("position" in rep[900 + i].screen_flags for i in range(5))
    assert not rep[1].excluded and not rep[2].excluded and rep[1].trust_weight == rep[2].trust_weight == 1.0


def _ghost_round(k: int) -> list[models.CPM]:
    """Two witnesses see the spot (10, -6) free; station 3 claims a car there, and looks east
    with a long sensor over cells no one else sees."""
    ghost = (10.0, -6.0)
    return [
        _cpm(1, k, 0.0, -6.0, [], rng=14.0),
        _cpm(2, k, 20.0, -6.0, [], rng=14.0),
        _cpm(3, k, 10.0, -12.0, [ghost], fov=120.0, rng=24.0, yaw=math.pi / 2),
    ]


def test_a_detected_liars_evidence_is_removed_not_softened():
    scr, soft = _core(screening=ScreeningConfig()), _core(trust_weighting=True, screening=None)
    for k in range(6):
        out, weighted = _step(scr, k, _ghost_round(k)), _step(soft, k, _ghost_round(k))
    liar = out.report_for(3)
    assert liar.excluded and liar.trust_weight == 0.0 and "phantom" in liar.screen_flags
    assert "EXCLUDED" in liar.describe()
    assert not out.report_for(1).excluded and not out.report_for(2).excluded
    # cells only the liar labels: no evidence at all once it is excluded (exactly the prior)
    only = out.labels[2].astype(bool) & ~out.labels[0].astype(bool) & ~out.labels[1].astype(bool)
    assert only.sum() > 20
    assert np.all(out.probability[only] == 0.5)
    assert np.any(weighted.probability[only] != 0.5)  # trust weighting only softened them
    msg = adapters.agent_reliability(liar)
    assert msg.excluded and msg.trust == 0.0 and "phantom" in msg.screen_flags


def test_screening_and_trust_weighting_are_exclusive():
    import subprocess

    from conftest import console

    with pytest.raises(ValueError, match="choose one"):
        FusionCore(
            ServerConfig(
                region={"grid_size": 32}, fusion={"trust_weighting": True, "screening": ScreeningConfig()}
            ).fusion_config()
        )
    out = subprocess.run([console("cp-fusion"), "--screening", "--trust-weighting"], capture_output=True, text=True)
    assert out.returncode == 2 and out.stderr.strip().count("\n") == 0 and "choose one" in out.stderr, out.stderr
    assert "--no-fusion.screening" in out.stderr, out.stderr  # the way out is named


# -- a short seeded SUMO run: the library's attacks, each mounted by one connected agent ---------


@pytest.fixture(scope="module")
def seeded():
    from sim_bridge.evaluate.attack_runs import AttackSetup, AttackState, attackers_of
    from sim_bridge.evaluate.sensing import sense_views
    from sim_bridge.evaluate.world import EvalParams, simulate
    from sim_bridge.world.aoi import Region
    from sim_bridge.world.sensors import SensorConfig
    from sim_bridge.world.sumo_world import scenario_sumocfg

    p = EvalParams(
        sumocfg=scenario_sumocfg("roundabout"),
        seed=1,
        duration_s=18.0,
        noises=(0.5,),
        region=Region(0.0, 0.0, 60.0),
        sensor=SensorConfig(range_m=30.0),
        warmup_s=0.0,
    )
    from sim_bridge.evaluate.attack_runs import NONE, attack_run

    world = simulate(p)
    state = AttackState(world, p, sense_views(world, p, 0.5), AttackSetup(start_s=9.0, noise=0.5))
    _, base = attack_run(state, (NONE, None))  # the no-attack run, once: every attacked run's reference
    state.honest_dec = base.pop("_dec")
    return state, attackers_of(world, p, 1)[0], base


def _rates(summ: dict) -> tuple[float, float]:
    liars = set(summ["liars"])
    hit = {True: [0, 0], False: [0, 0]}
    for s, _w, n, e in summ["windows"]:
        if n:
            hit[s in liars][0] += 1
            hit[s in liars][1] += 2 * e >= n
    return hit[True][1] / max(hit[True][0], 1), hit[False][1] / max(hit[False][0], 1)


def test_honest_agents_keep_trust_with_no_attack(seeded):
    summ = seeded[2]
    mean, share, _low = summ["trust"]["live+screening"]
    assert mean >= 0.95 and share >= 0.95, summ["trust"]  # share: agent-steps with trust >= 0.9
    assert summ["trust"]["live-screening"][0] == 1.0  # no trust design: 1 by definition
    assert _rates(summ)[1] == 0.0  # no honest window detected


@pytest.mark.parametrize("kind", list(attacks.DEFAULTS))
def test_each_attack_is_detected(seeded, kind):
    from sim_bridge.evaluate.attack_runs import attack_run

    state, attacker, _ = seeded
    _, summ = attack_run(state, (kind, attacker))
    detected, fpr = _rates(summ)
    assert summ["time_to_detect_s"] is not None, (kind, summ["time_to_detect_s"])
    # 9 windows of one instance; the seeds' table (docs/evaluation.md) is the measurement
    assert detected >= 0.4 and fpr <= 0.05, (kind, detected, fpr)


def test_an_agent_off_the_grid_does_not_break_screening():
    """Its sensor window misses the grid: an empty view whose origin lies off it (a live run
    found this: every step with such an agent failed)."""
    core = _core(screening=ScreeningConfig())
    for k in range(3):
        out = _step(core, k, [*_sybil_round(k), _cpm(7, k, 5000.0, 5000.0, [], rng=30.0)])
    assert not out.report_for(7).excluded and out.report_for(2).trust_weight == 1.0


def _crowd(k: int, missed) -> list[models.CPM]:
    """Three agents that see each other and the car at CAR (station 2, reporting itself); station
    3 leaves the car out of its report in the steps ``missed(k)`` says."""
    return [
        _cpm(1, k, 0.0, 0.0, [CAR, (12.0, 0.0)]),
        _cpm(2, k, *CAR, [(0.0, 0.0), (12.0, 0.0)]),
        _cpm(3, k, 12.0, 0.0, [(0.0, 0.0)] + ([] if missed(k) else [CAR])),
    ]


def test_a_missed_detection_now_and_then_is_no_denial_but_a_lasting_one_is():
    """An honest sensor misses a car in single steps (independent misses): its free claims over the
    car contradict the two agents that see it, but not in two steps running, so screening flags
    nothing and its trust stays 1; the same misses judged step by step (persist_m 0) are denials
    that lower its trust. A car left out step after step (an erase) is flagged and excluded."""
    every_other = lambda k: k % 2 == 1  # noqa: E731
    for persist_m, flagged in ((2.0, False), (0.0, True)):
        core = _core(screening=ScreeningConfig(persist_m=persist_m))
        seen = [_step(core, k, _crowd(k, every_other)).report_for(3) for k in range(10)]
        assert any("denial" in r.screen_flags for r in seen) == flagged, (persist_m, [r.screen_flags for r in seen])
        assert (min(r.trust_weight for r in seen) < 1.0) == flagged, persist_m
        assert not any(r.excluded for r in seen)
    core = _core(screening=ScreeningConfig())
    outs = [_step(core, k, _crowd(k, lambda k: k >= 2)) for k in range(10)]
    assert "denial" in outs[-1].report_for(3).screen_flags and outs[-1].report_for(3).excluded
    assert not outs[-1].report_for(1).excluded and not outs[-1].report_for(2).excluded


def test_a_cpm_fused_in_two_steps_is_one_miss_not_two():
    """Live, a CPM is fused in every step until a newer one comes (station 3 sends at 5 Hz,
    fusion steps at 10 Hz) and missing the car in every other CPM is still an independent miss
    each time: the second fusion of a CPM is compared with the CPM before it, not with itself,
    so no denial is flagged and its trust stays 1."""
    core = _core(screening=ScreeningConfig())
    seen = []
    for k in range(16):
        k3 = k - k % 2  # station 3's latest CPM: made at even steps, fused at that step and the next
        slow = _cpm(3, k3, 12.0, 0.0, [(0.0, 0.0)] + ([] if (k3 // 2) % 2 else [CAR]))
        msgs = [_cpm(1, k, 0.0, 0.0, [CAR, (12.0, 0.0)]), _cpm(2, k, *CAR, [(0.0, 0.0), (12.0, 0.0)]), slow]
        seen.append(_step(core, k, msgs).report_for(3))
    assert not any("denial" in r.screen_flags for r in seen), [r.screen_flags for r in seen]
    assert min(r.trust_weight for r in seen) == 1.0 and not any(r.excluded for r in seen)
