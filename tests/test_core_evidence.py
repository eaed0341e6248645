"""Each fusion model option of FusionConfig, and the one message -> AgentInput converter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cp_fusion_server import adapters
from cp_fusion_server.core import AgentInput, FusionConfig, FusionCore, GridSpec, ParticleFilterBank, PFParams
from cp_fusion_server.core.calibration import BinCounter
from cp_fusion_server.core.evidence import CalibratedEvidence, EvidenceTable, SoftEvidence
from cp_fusion_server.core.registration import RegistrationConfig
from cp_fusion_server.presets import paper_config, paper_fusion
from cp_schemas import models

PAPER_PF = PFParams(**paper_fusion()["particles"])  # the paper preset's filters

SPEC = GridSpec.from_region(-40, -40, 40, 40, 0.5)
CAR = np.array([[10.0, 0.0, 0.0, 0.0, 0.0, 4.5, 1.8, 1.0]])


def _cell(x: float, y: float) -> tuple[int, int]:
    r, c = SPEC.world_to_cell(x, y)
    return int(r), int(c)


def _agents(pos_std: float = 1.5, t_ns: int = 0, dx: float = 0.0) -> list[AgentInput]:
    return [
        AgentInput(station_id=1, t_ns=t_ns, x=0.0, y=0.0, yaw=0.0, pos_std=pos_std, objects=CAR.copy()),
        AgentInput(
            station_id=2,
            t_ns=t_ns,
            x=20.0 + dx,
            y=0.0,
            yaw=math.pi,
            pos_std=pos_std,
            objects=CAR.copy() + np.array([[dx, 0, 0, 0, 0, 0, 0, 0]]),
        ),
    ]


def _table(ratio_occ: float = 8.0) -> EvidenceTable:
    n_occ = [[100] * 10 + [int(100 * ratio_occ)] * 10]
    n_free = [[900] * 10 + [100] * 10]
    return EvidenceTable(sigmas_m=[1.5], n_occ=n_occ, n_free=n_free, source={"map": "unit", "seed": 0})


def test_soft_evidence_softens_a_poorly_localized_claim_but_not_far_cells():
    binary = FusionCore(paper_config(grid=SPEC)).step(0, _agents())
    soft = FusionCore(paper_config(grid=SPEC, evidence=SoftEvidence(sigma_scale=1.0))).step(0, _agents())
    r, c = _cell(10.0, 0.0)
    assert 0.5 < soft.probability[r, c] < binary.probability[r, c]  # less sure of a claim made 1.5 m uncertain
    rf, cf = _cell(0.0, 20.0)
    assert soft.probability[rf, cf] == pytest.approx(binary.probability[rf, cf], abs=1e-6)  # far: the same
    assert soft.uncertain_fraction != binary.uncertain_fraction  # reported from the soft posterior


def test_calibrated_evidence_uses_the_table_and_its_prior_inside_the_joint_fov_only():
    tab = _table()
    with_prior = FusionCore(paper_config(grid=SPEC, evidence=CalibratedEvidence(table=tab))).step(0, _agents())
    no_prior = FusionCore(paper_config(grid=SPEC, evidence=CalibratedEvidence(table=tab, occupied_prior=False)))
    out = no_prior.step(0, _agents())
    prior = math.log(sum(tab.n_occ[0]) / sum(tab.n_free[0]))
    d = with_prior.logodds - out.logodds
    assert np.allclose(d[with_prior.joint_fov], prior) and np.all(d[~with_prior.joint_fov] == 0.0)
    assert np.all(with_prior.probability[~with_prior.joint_fov] == 0.5)


def test_calibrated_prior_is_not_carried_over_in_predict_mode():
    # a table with no information in any bin: the posterior is the prior (+ the tracked state)
    flat = EvidenceTable(sigmas_m=[1.5], n_occ=[[10] * 20], n_free=[[90] * 20])
    cfg = paper_config(grid=SPEC, tracking_mode="predict", evidence=CalibratedEvidence(table=flat))
    core = FusionCore(cfg)
    first = core.step(0, _agents())
    second = core.step(100_000_000, _agents(t_ns=100_000_000))
    r, c = _cell(5.0, 5.0)
    assert first.joint_fov[r, c] and first.logodds[r, c] == pytest.approx(math.log(10 / 90))
    assert second.logodds[r, c] == pytest.approx(math.log(10 / 90))  # not twice the base rate


def test_evidence_table_hash_is_checked_and_rows_chosen_by_reported_noise():
    tab = EvidenceTable(sigmas_m=[0.0, 1.0, 2.0], n_occ=[[1] * 20] * 3, n_free=[[2] * 20] * 3)
    assert len(tab.sha256) == 64 and tab.row_for(0.4) == 0 and tab.row_for(1.6) == 2
    data = tab.model_dump()
    data["n_occ"][1][3] = 7
    with pytest.raises(ValueError, match="hash mismatch"):
        EvidenceTable.model_validate(data)
    with pytest.raises(ValueError):
        EvidenceTable(sigmas_m=[1.0, 0.5], n_occ=[[0] * 20] * 2, n_free=[[0] * 20] * 2)
    cfg = FusionConfig.model_validate({"grid": SPEC.model_dump(), "evidence": {"kind": "soft", "sigma_scale": 0.25}})
    assert isinstance(cfg.evidence, SoftEvidence) and cfg.evidence.sigma_scale == 0.25


def test_bin_counter_counts_labelled_cells_by_truth():
    out = FusionCore(paper_config(grid=SPEC)).step(0, _agents())
    truth = np.zeros(SPEC.shape, bool)
    r, c = _cell(10.0, 0.0)
    truth[r - 2 : r + 3, c - 4 : c + 5] = True
    counter = BinCounter([1.5])
    counter.add(0, out, truth, np.ones(SPEC.shape, bool))
    table = counter.table({"map": "unit"})
    assert sum(table.n_occ[0]) > 0 and sum(table.n_free[0]) > sum(table.n_occ[0])
    assert sum(table.n_occ[0][10:]) > sum(table.n_occ[0][:10])  # true cells are mostly labelled occupied
    assert table.source["map"] == "unit" and len(table.sha256) == 64


@pytest.mark.parametrize("model, lateral", [("paper", True), ("centre", False)])
def test_motion_models(model, lateral):
    bank = ParticleFilterBank(
        PAPER_PF.model_copy(update={"process_std_xy": 0.0, "process_std_yaw": 0.0, "motion_model": model}), rng=1
    )
    bank.update(1, 0, 0.0, 0.0, 0.0, 10.0, 0.5, (0.02, 0.002))
    est = bank.update(1, 100_000_000, 1.0, 0.0, 0.05, 10.0, 0.5, (1e4, 1e4))  # flat weights: the prediction
    assert est.x == pytest.approx(1.0, abs=0.02) and est.yaw == pytest.approx(0.05, abs=0.005)
    # paper: the reference point half a wheelbase ahead slips left by v·tanφ/2·dt = ω·l/2·dt
    expect_y = 0.5 * 0.05 * 1.0 + (0.5 * 2.7 / 2 * 0.1 if lateral else 0.0)
    assert est.y == pytest.approx(expect_y, abs=0.01)


def test_registration_moves_a_misplaced_view_onto_the_others_and_reports_it():
    # agent 2 believes it is 2 m east of where it is: its car lands 2 m east of agent 1's
    agents = _agents(pos_std=2.0)
    agents[1].x += 2.0
    agents[1].objects[:, 0] += 2.0
    agents.append(AgentInput(station_id=3, t_ns=0, x=10.0, y=15.0, yaw=-math.pi / 2, pos_std=0.1, objects=CAR.copy()))
    agents[0].pos_std = 0.1
    out = FusionCore(paper_config(grid=SPEC, registration=RegistrationConfig())).step(0, agents)
    assert out.shifts[1] == (0, 0) and out.shifts[3] == (0, 0)
    assert out.shifts[2][1] <= -2  # moved back west by about 4 cells
    plain = FusionCore(paper_config(grid=SPEC)).step(0, agents)
    r, c = _cell(13.5, 0.0)  # inside the misplaced copy of the car (9.75 … 14.25 m), outside the car
    assert out.probability[r, c] < plain.probability[r, c]  # the misplaced copy of the car is gone


def _cpm(**over) -> models.CPM:
    base = dict(
        header=models.Header(station_id=7, seq=1, generation_time_ns=5),
        originating_vehicle=models.OriginatingVehicle(x=1.0, y=2.0, x_std=0.0, y_std=0.0, yaw_std=0.0),
    )
    return models.CPM(**{**base, **over})


def test_converter_floors_stds_and_falls_back_to_the_last_sensor_container():
    a = adapters.agent_input(_cpm())
    assert a.pos_std == adapters.MIN_POS_STD_M and a.yaw_std == adapters.MIN_YAW_STD_RAD
    assert a.sensors == [(2 * math.pi, 50.0, 0.0, 0.0, 0.0)]  # the CPM's own (default) container
    last = [models.SensorInfo(fov_deg=90.0, range_m=30.0)]
    b = adapters.agent_input(_cpm(sensors=[]), last)
    assert b.sensors == [(math.radians(90.0), 30.0, 0.0, 0.0, 0.0)]
    none = adapters.agent_input(_cpm(sensors=[]))
    assert none.sensors == []
    out = FusionCore(paper_config(grid=SPEC)).step(5, [none])
    # no field of view invented for a sender that never said: only its own footprint is labelled
    assert 0 < np.count_nonzero(out.joint_fov) <= 11 * 5 and out.views[0].n_visible == out.joint_fov.sum()
    view = models.AgentView(station_id=7, time_ns=5, ego=_cpm().originating_vehicle, sensors=[])
    v = adapters.agent_input(view, last)
    assert (v.station_id, v.t_ns, v.sensors, v.pos_std) == (7, 5, b.sensors, adapters.MIN_POS_STD_M)
