"""Calibration jobs: the forward sensor model and the calibrated evidence tables, each measured
on its own SUMO run (never the scored one). The counting itself is the core's
(``cp_fusion_server.core.calibration``)."""

from __future__ import annotations

import numpy as np

from cp_fusion_server.core import FusionConfig, FusionCore
from cp_fusion_server.core.calibration import BinCounter
from cp_fusion_server.core.evidence import BinaryEvidence, EvidenceTable
from cp_fusion_server.presets import paper_config
from cp_schemas.config_tree import merge

from .sensing import sense
from .variants import base_overrides, calibration_key, variant_setup
from .world import EvalParams, World, fusion_steps, simulate

__all__ = [
    "calibrate_sensor_model",
    "calibration_params",
    "calibrate_evidence",
    "calibration_source",
    "calibrate_tables",
    "CALIB_SEED_OFFSET",
    "CALIB_DURATION_S",
]

CALIB_SEED_OFFSET = 1000


CALIB_DURATION_S = 60.0


def calibrate_sensor_model(p: EvalParams, seed_offset: int = 1000, duration_s: float = 60.0, every: int = 5) -> dict:
    """Measure the virtual sensor's forward model (the paper's "known individual perception
    model") on a *separate* calibration run (seed + ``seed_offset``, noise 0): over the AOI
    cells each agent labels, P(M=1|A=1) = occupied labels on truly occupied cells / truly
    occupied labelled cells, P(M=1|A=0) likewise on free cells. Each agent's labels come from
    the core's ``compute_view`` at its reported pose with its perceived objects, exactly as
    in fusion step 2."""
    from cp_fusion_server.core import compute_view

    q = EvalParams(**{**p.__dict__, "seed": p.seed + seed_offset, "duration_s": min(duration_s, p.duration_s * 2)})
    world = simulate(q)
    views = sense(world, q, 0.0)
    n = np.zeros((2, 2), dtype=np.int64)  # [truth, label_occ]
    for k in fusion_steps(q, len(world.tables))[::every]:
        truth = world.truth[k]
        for s, a in views[k].items():
            v = compute_view(
                world.spec,
                s,
                np.array([a.x, a.y, a.yaw]),
                a.sensor_list(),
                np.asarray(a.objects)[:, [0, 1, 4, 5, 6]],
                ego_size=(a.length, a.width),
                static=world.static,
            )
            lab = v.full_labels(world.spec)[world.crop]
            vis = (lab > 0) & world.aoi
            occ = lab == 2
            n[1, 1] += np.count_nonzero(vis & occ & truth)
            n[1, 0] += np.count_nonzero(vis & ~occ & truth)
            n[0, 1] += np.count_nonzero(vis & occ & ~truth)
            n[0, 0] += np.count_nonzero(vis & ~occ & ~truth)
    p11 = n[1, 1] / max(n[1].sum(), 1)
    p10 = n[0, 1] / max(n[0].sum(), 1)
    clip = lambda x: float(min(max(x, 1e-3), 1 - 1e-3))  # noqa: E731
    return {
        "p_m1_given_a1": clip(p11),
        "p_m1_given_a0": clip(p10),
        "seed": q.seed,
        "duration_s": q.duration_s,
        "cells": n.tolist(),
    }


def calibration_params(p: EvalParams) -> EvalParams:
    """The calibration run of an evaluation: its own SUMO run (seed + 1000), never the scored one."""
    return EvalParams(
        **{**p.__dict__, "seed": p.seed + CALIB_SEED_OFFSET, "duration_s": min(CALIB_DURATION_S, p.duration_s * 2)}
    )


def calibrate_evidence(
    world: World, p: EvalParams, config: FusionConfig, noises: tuple[float, ...], source: dict
) -> EvidenceTable:
    """An ``EvidenceTable`` measured on ``world`` (a calibration run): at each noise level all
    connected agents are fused with ``config`` (its localization and registration; binary
    evidence) and every labelled AOI cell is counted by bin and truth (``core.calibration``)."""
    config = config.model_copy(update={"evidence": BinaryEvidence()})
    counter = BinCounter(list(noises))
    mask = np.zeros(world.spec.shape, dtype=bool)
    mask[world.crop] = world.aoi
    truth = np.zeros_like(mask)
    gx0, gy0, gx1, gy1 = world.spec.extent
    step_ns = int(round(world.step_s * 1e9))
    for row, noise in enumerate(noises):
        views = sense(world, p, noise)
        core = FusionCore(config, static_occluders=world.static)
        for k in fusion_steps(p, len(world.tables)):
            agents = [a for a in views[k].values() if gx0 <= a.x < gx1 and gy0 <= a.y < gy1]
            if not agents:
                continue
            out = core.step((k + 1) * step_ns, agents)
            if (k + 1) * world.step_s < p.warmup_s:
                continue
            truth[world.crop] = world.truth[k]
            counter.add(row, out, truth, mask)
    return counter.table(source)


def calibration_source(p: EvalParams, config: FusionConfig) -> dict:
    """What an evidence table states about its making."""
    return {
        "map": str(p.sumocfg),
        "seed": p.seed,
        "duration_s": p.duration_s,
        "warmup_s": p.warmup_s,
        "resolution_m": p.resolution,
        "sensor_range_m": p.sensor.range_m,
        "connected": p.connected,
        "motion_model": config.particles.motion_model,
        "registration": "on" if config.registration else "off",
        "cooperative_localization": "on" if config.cooperative_localization else "off",
    }


def calibrate_tables(p: EvalParams, keys_: list[str]) -> dict[str, EvidenceTable]:
    """One table per calibration key (shared settings), on one calibration run."""
    if not keys_:
        return {}
    q = calibration_params(p)
    world = simulate(q)
    out = {}
    for key in keys_:
        over = merge(base_overrides(p), variant_setup(_variant_of_key(p, key)).overrides)
        cfg = paper_config(world.spec, **{"seed": q.seed, **over})
        out[key] = calibrate_evidence(world, q, cfg, tuple(p.noises), calibration_source(q, cfg))
    return out


def _variant_of_key(p: EvalParams, key: str) -> str:
    return next(v for v in p.variants if calibration_key(v) == key)
