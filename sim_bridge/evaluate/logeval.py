"""``cp-eval --mcap LOG``: a recorded live run scored two ways, under the one protocol.

* ``published`` — the grids the server published, against the recorded truth grids of the
  same steps (``published.py``): what a user of the live system got;
* ``refused`` — the log's CPMs re-fused in-process, frame by frame, with the recorded server's
  own configuration (from its reliability reports), for ego / cp3 / cp6: what the core gives
  on the same inputs without the live timing (each agent's latest CPM at each truth frame).

Both are scored for each ego's time of presence; ``difference`` = published − refused (cp6).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from cp_schemas.errors import NothingToScore
from sim_bridge.world.aoi import net_file_of

from .aggregate import SCORES, aggregate, tables_by_variant
from .mcap_source import read_log
from .published import published_counts, read_published, recorded_config
from .runner import run_evaluation
from .world import EvalParams, build_world, members, scored_frames

__all__ = ["evaluate_log"]


def recorded_server(config_json: str) -> tuple[dict, dict]:
    """The recorded server's settings as the configuration tree (a report recorded before the
    tree is translated: cp_fusion_server.recorded_config) and its FusionConfig fields, all but
    its grid (the evaluation has its own)."""
    from cp_fusion_server.recorded_config import from_recorded

    cfg = from_recorded(config_json)
    return json.loads(cfg.recorded_json()), json.loads(cfg.fusion_config().model_dump_json(exclude={"grid"}))


def evaluate_log(params: EvalParams, log: Path, scenario: str, fusion_hz: float, mode: str) -> dict:
    """Results of ``mode`` (published | refused | both) on one recorded run."""
    tables, views, occluders, step_s, noise, log_info = read_log(log)
    table_steps = log_info.pop("truth_steps")
    params.step_length = step_s
    params.fusion_every = 1 if mode != "refused" else max(1, int(round(1.0 / (fusion_hz * step_s))))
    params.noises = (round(noise, 2),)
    params.variants = ("baseline",)
    params.duration_s = len(tables) * step_s
    cfg_json = recorded_config(log, scenario)
    server_config = None
    if cfg_json is not None:
        server_config, params.fusion_overrides = recorded_server(cfg_json)
    net = net_file_of(params.sumocfg) if params.sumocfg is not None else None
    world = build_world(params, tables, occluders, net)
    res = run_evaluation(params, world=world, views=views) if mode != "published" else _empty(params, world)
    res["params"]["mcap"] = {**log_info, "server_config": server_config, "mode": mode}
    if mode == "refused":
        return res
    try:
        fused, truth = read_published(log, scenario)
        counts = published_counts(world, params, fused, truth, int(round(step_s * 1e9)), table_steps)
    except NothingToScore as err:
        if mode == "published":
            raise
        # --score both on a log whose server grids are missing or miss the region: say so
        print(f"cp-eval: {err}; scoring the re-fusion only", file=sys.stderr)
        res["published"] = {"missing": str(err)}
        return res
    n = params.noises[0]
    egos = [s for s in world.stations if world.in_region[s].any()]
    _, times, scored = scored_frames(world, params, egos)
    mem = members(world, egos[0], "cp6") if egos else ()
    evals = [("published", float(n), e, "cp6", mem) for e in egos]
    per_eval = aggregate(evals, {("published", float(n), mem): counts}, scored, times, world.step_s)
    pub = tables_by_variant(per_eval, ["published"], ["cp6"], [n])["published"]
    res["published"] = {
        "table": pub,
        "grids": len(fused),
        "scored_frames": int((counts[:, 0] >= 0).sum()),
        "per_evaluation": [{k: v for k, v in r.items() if k != "_series"} for r in per_eval],
    }
    if "cp6" in res.get("table", {}):
        key = f"{n:g}"
        ref = res["table"]["cp6"][key]
        res["difference"] = {"cp6": {key: {s: pub["cp6"][key][s] - ref[s] for s in SCORES}}}
    return res


def _empty(params: EvalParams, world) -> dict:
    return {
        "table": {},
        "variants": {},
        "evaluations": 0,
        "fusion_runs": 0,
        "per_evaluation": [],
        "params": {
            "seed": params.seed,
            "sensor_model": "as recorded",
            "region": world.region.to_dict(),
            "aoi_cells": int(world.aoi.sum()),
            "stations": world.stations,
        },
        "timing_s": {},
        "_series": [],
        "_snapshots": {},
    }
