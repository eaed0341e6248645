"""The extension variants of cp-eval: unit checks of the wrappers and a short real-SUMO run."""

import math

import numpy as np
import pytest

from cp_fusion_server.core import AgentInput, GridSpec
from cp_fusion_server.core.coloc import CoopLocConfig, cooperative_fix
from cp_fusion_server.core.fov import AgentView
from cp_fusion_server.core.registration import shift_view
from sim_bridge.evaluate.runner import EvalParams, run_evaluation
from sim_bridge.world.aoi import Region
from sim_bridge.world.sensors import SensorConfig
from sim_bridge.world.sumo_world import scenario_sumocfg


def test_cooperative_fix_averages_independent_detections():
    # agent 1 reports (2, 0) with σ 2 though it is at (0, 0); agents 2 and 3 see it at (0, 0)
    obj = np.array([[0.0, 0.0, 0, 0, 0, 4.5, 1.8, 1.0]])
    a1 = AgentInput(
        station_id=1, t_ns=0, x=2.0, y=0.0, yaw=0.0, pos_std=2.0, objects=np.array([[12.0, 0, 0, 0, 0, 4.5, 1.8, 1.0]])
    )
    a2 = AgentInput(station_id=2, t_ns=0, x=10.0, y=0.0, yaw=0.0, pos_std=0.3, objects=obj)
    a3 = AgentInput(station_id=3, t_ns=0, x=0.0, y=10.0, yaw=0.0, pos_std=0.3, objects=obj)
    f1, f2, f3 = cooperative_fix([a1, a2, a3], CoopLocConfig())
    # two detections with σ² = 0.09 + 0.09 each against one report with σ² = 4
    w_obs, w_rep = 2 / 0.18, 1 / 4.0
    assert f1.x == pytest.approx(2.0 * w_rep / (w_rep + w_obs), abs=1e-9)
    assert f1.pos_std == pytest.approx(1 / math.sqrt(w_rep + w_obs))
    assert f1.objects[0, 0] == pytest.approx(12.0 + (f1.x - 2.0))  # objects move with the pose
    assert f2.x == pytest.approx(10.0, abs=0.5)  # nobody detects agents 2, 3 near their reports
    # far detections are gated out: nothing changes
    lone = cooperative_fix([a1.__class__(**{**a1.__dict__, "x": 50.0}), a2], CoopLocConfig())[0]
    assert lone.x == 50.0 and lone.pos_std == 2.0


def test_shift_view_clips_to_grid():
    spec = GridSpec.from_region(0, 0, 5, 5, 1.0)
    lab = np.ones((3, 3), np.uint8)
    lab[1, 1] = 2
    v = AgentView(
        station_id=1,
        r0=1,
        c0=1,
        labels=lab,
        occ_rows=np.array([2]),
        occ_cols=np.array([2]),
        ego_rows=np.array([2]),
        ego_cols=np.array([2]),
        obj_cells=np.zeros(0, np.int64),
        obj_covered=np.zeros(0, np.int64),
    )
    s = shift_view(v, 2, -2, spec)
    assert (s.r0, s.c0) == (3, 0) and s.labels.shape == (2, 2)
    assert list(s.occ_rows) == [4] and list(s.occ_cols) == [0]
    full = s.full_labels(spec)
    assert full[4, 0] == 2 and full.sum() == 2 + 3


def test_extension_variants_run_on_sumo():
    p = EvalParams(
        sumocfg=scenario_sumocfg("roundabout"),
        seed=3,
        duration_s=12.0,
        noises=(1.0,),
        configs=("ego", "cp6"),
        region=Region(0.0, 0.0, 60.0),
        sensor=SensorConfig(range_m=30.0),
        variants=(
            "baseline",
            "delay200",
            "delay200+comp",
            "misbehave+trust",
            "pfmatch+locaware",
            "pfmatch+calocc+prior",
            "register",
            "coloc",
            "predict",
        ),
        warmup_s=2.0,
        jobs=2,
        progress=False,
        snapshot=False,
        sensor_model=(0.9, 0.006),
    )
    res = run_evaluation(p)
    for v, d in res["variants"].items():
        for cfg in ("ego", "cp6"):
            cell = d["table"][cfg]["1"]
            for m in ("fov", "occ_recall", "occ_precision", "unocc_recall", "unocc_precision"):
                assert 0.0 <= cell[m] <= 1.0, (v, cfg, m, cell[m])
    # same inputs, so the same joint FoV (delay moves it only by the 0.2 s shift)
    assert res["variants"]["coloc"]["table"]["cp6"]["1"]["fov"] == pytest.approx(
        res["table"]["cp6"]["1"]["fov"], abs=0.05
    )
