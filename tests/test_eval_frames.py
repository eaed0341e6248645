"""Evaluation work that cannot change a score is skipped: each fusion run stops at the last
frame any of its evaluations scores and counts only scored frames; the counts by cell index
equal the dense confusion counts. Real SUMO on a generated map (count:N, so egos come and go)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
from helpers.maps import map_cfg

from sim_bridge.evaluate.fusion_runs import confusion_row
from sim_bridge.evaluate.metrics import COUNT_KEYS, confusion
from sim_bridge.evaluate.runner import EvalParams, run_evaluation, simulate
from sim_bridge.world.aoi import net_file_of
from sim_bridge.world.region import auto_region
from sim_bridge.world.sensors import SensorConfig


def _plain(o):
    """Scores as JSON text, NaN spelled out (NaN != NaN would fail any comparison)."""
    return json.dumps(o, sort_keys=True, default=lambda x: x.item() if hasattr(x, "item") else str(x))


def test_runs_stopped_at_the_last_scored_frame_score_exactly_the_same():
    cfg = map_cfg("grid")
    p = EvalParams(
        sumocfg=cfg,
        duration_s=20.0,
        noises=(0.0, 2.0),
        region=auto_region(cfg, net_file_of(cfg), 120.0),
        connected="count:3",
        settle_s=30.0,
        sensor=SensorConfig(range_m=30.0),
        sensor_model=(0.9, 0.1),
        progress=False,
    )
    world = simulate(p)
    full = run_evaluation(dataclasses.replace(p, scored_frames_only=False), world=world)
    cut = run_evaluation(p, world=world)
    # less work: runs stop early (egos leave the region, count:N replaces them) ...
    assert cut["fused_frames"] < full["fused_frames"], (cut["fused_frames"], full["fused_frames"])
    assert len(cut["params"]["egos"]) > 3
    # ... and not one score differs, in any evaluation, table cell or snapshot
    assert _plain(cut["per_evaluation"]) == _plain(full["per_evaluation"])
    assert _plain(cut["table"]) == _plain(full["table"])
    assert set(cut["_snapshots"]) == set(full["_snapshots"]) == {"ego", "cp3", "cp6"}
    for c, snap in full["_snapshots"].items():
        assert np.array_equal(snap["prob"], cut["_snapshots"][c]["prob"])
    rows = [r for r in cut["per_evaluation"] if r["frames"] > 0]
    assert rows and all(math.isfinite(r["fov"]) for r in rows)


def test_counts_by_cell_index_equal_the_dense_confusion():
    rng = np.random.default_rng(3)
    shape = (60, 80)
    for _ in range(20):
        prob = rng.choice([0.2, 0.5, 0.8], size=shape).astype(np.float32)
        seen = rng.random(shape) < 0.7
        aoi = rng.random(shape) < 0.6
        truth = rng.random(shape) < 0.1
        own = np.zeros(shape, dtype=bool)
        own[rng.integers(0, 60, 30), rng.integers(0, 80, 30)] = True  # partly on truth, partly not
        own[truth & (rng.random(shape) < 0.3)] = True
        row = confusion_row(prob, seen, aoi, np.flatnonzero(truth), np.flatnonzero(own))
        dense = confusion(prob, truth, seen, aoi)
        dense_x = confusion(prob, truth, seen, aoi & ~own)
        assert row == [dense[k] for k in COUNT_KEYS] + [dense_x[k] for k in COUNT_KEYS]
