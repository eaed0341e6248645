"""cp-bench eval: ``cp-eval``'s fusion runs on 1 and on N worker processes, in one command.

The same simulation, sensing and task list are fused twice (``--jobs 1``, then ``--jobs N``);
the figure is the wall-time ratio of the fusion phase and of the whole evaluation (both
include the workers' start-up and the transfer of the run state to them).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

from sim_bridge.evaluate.runner import run_evaluation
from sim_bridge.evaluate.world import EvalParams, simulate
from sim_bridge.world.aoi import Region
from sim_bridge.world.sensors import SensorConfig
from sim_bridge.world.sumo_world import scenario_sumocfg


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="cp-bench eval", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="roundabout")
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds")
    p.add_argument("--noise", default="0,2", help="localization sigma list, m")
    p.add_argument("--jobs", type=int, default=2, help="worker processes of the parallel run")
    p.add_argument("--seed", type=int, default=42)
    a = p.parse_args(argv)
    params = EvalParams(
        sumocfg=scenario_sumocfg(a.scenario),
        seed=a.seed,
        duration_s=a.duration,
        noises=tuple(float(x) for x in a.noise.split(",")),
        region=Region(0.0, 0.0, 60.0),
        sensor=SensorConfig(range_m=30.0),
        sensor_model=(0.904, 0.0056),
        progress=False,
        snapshot=False,
    )
    world = simulate(params)
    out = {}
    for jobs in (1, a.jobs):
        t0 = time.monotonic()
        res = run_evaluation(replace(params, jobs=jobs), world=world)
        out[jobs] = (time.monotonic() - t0, res["timing_s"]["fuse"], res["fusion_runs"], res["table"])
        print(f"jobs {jobs}: {out[jobs][2]} fusion runs, fusion {out[jobs][1]:.1f} s, evaluation {out[jobs][0]:.1f} s")
    same = json.dumps(out[1][3], sort_keys=True) == json.dumps(out[a.jobs][3], sort_keys=True)
    print(
        f"speed-up with {a.jobs} jobs: fusion {out[1][1] / out[a.jobs][1]:.2f}x, evaluation "
        f"{out[1][0] / out[a.jobs][0]:.2f}x; tables identical: {same}"
    )
    return 0 if same else 1
