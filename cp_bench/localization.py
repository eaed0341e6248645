"""cp-bench localization: how well the fusion places the agents, on a cp-eval run.

    cp-bench localization                      # roundabout, tuning seed 1, 60 s, σ 1 and 2 m
    cp-bench localization --seed 1 --noise 2 --duration 30

Two figures a person tuning the particle filter needs, from one simulated run:

* **The motion model's residual**: per SUMO step, a connected vehicle's true centre against the
  centre model's prediction from the previous step (reported speed and yaw rate, midpoint
  heading), as rms metres per step and as the equivalent process noise (m/√s). Process noise
  far above it lets the filter forget reports it could have averaged; below it, the filter lags
  in turns.
* **The pose error of the fused agents**: the cp6 agents fused by the shipped default
  (``live``) and the variants given, the estimated centre (after box consensus, as the FoV and
  the evidence use it) against the truth, by the agent's age in the fusion (steps since it was
  first fused, when its filter started from one report), beside the ideal: the error of the
  plain mean of an agent's first n reports (what a filter with a perfect motion model reaches).
"""

from __future__ import annotations

import argparse

import numpy as np

from cp_fusion_server.core import FusionCore
from sim_bridge.evaluate.runner import prepare
from sim_bridge.evaluate.variants import VARIANTS, fusion_config
from sim_bridge.evaluate.world import EvalParams, World, fusion_steps, members

AGE_BANDS = ((0, 10), (10, 30), (30, 60), (60, 100), (100, 10**9))


def motion_residual(world: World) -> tuple[float, float, int]:
    """(rms m per step, equivalent m/√s, steps) of the centre model over the connected vehicles."""
    res = []
    for s in world.stations:
        rows = [t[t["station_id"] == s] for t in world.tables]
        for a, b in zip(rows, rows[1:]):
            if not (len(a) and len(b)):
                continue
            a0, b0 = a[0], b[0]
            th = a0["yaw"] + 0.5 * b0["yaw_rate"] * world.step_s
            px = a0["x"] + b0["speed"] * np.cos(th) * world.step_s
            py = a0["y"] + b0["speed"] * np.sin(th) * world.step_s
            res.append((b0["x"] - px, b0["y"] - py))
    r = np.asarray(res, dtype=float).reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum(r**2, axis=1)))) if len(r) else float("nan")
    per_axis = float(np.sqrt(np.mean(r**2))) if len(r) else float("nan")
    return rms, per_axis / np.sqrt(world.step_s), len(r)


def pose_errors(world: World, p: EvalParams, views: list[dict], variant: str) -> tuple[np.ndarray, np.ndarray]:
    """(error m, age in steps) of every fused cp6 agent-step after the warm-up."""
    core = FusionCore(fusion_config(world, p, variant, {}), static_occluders=world.static)
    mem = members(world, world.stations[0], "cp6")
    step_ns = int(round(world.step_s * 1e9))
    warm = int(round(p.warmup_s / world.step_s))
    first: dict[int, int] = {}
    err, age = [], []
    for k in fusion_steps(p, len(world.tables)):
        agents = [views[k][s] for s in mem if s in views[k] and world.present[s][k]]  # as fuse_run
        if not agents:
            continue
        out = core.step((k + 1) * step_ns, agents)
        for sid, pose in zip(out.station_ids, out.poses):
            first.setdefault(sid, k)
            truth = world.pos[sid][k]
            if k >= warm and np.isfinite(truth).all():
                err.append(float(np.hypot(*(pose[:2] - truth))))
                age.append(k - first[sid])
    return np.asarray(err), np.asarray(age)


def ideal_rms(sigma: float, age: np.ndarray) -> float:
    """rms error of the mean of n = age + 1 white 2-D reports of std ``sigma`` per axis."""
    return float(np.sqrt(np.mean(2.0 * sigma**2 / (age + 1)))) if len(age) else float("nan")


def _row(name: str, err: np.ndarray, age: np.ndarray, sigma: float) -> str:
    cells = []
    for lo, hi in AGE_BANDS:
        sel = (age >= lo) & (age < hi)
        if sel.any():
            cells.append(f"{np.sqrt(np.mean(err[sel] ** 2)):5.2f} ({ideal_rms(sigma, age[sel]):4.2f})")
        else:
            cells.append("    –       ")
    return f"{name:24s} " + "  ".join(cells) + f"   all {np.sqrt(np.mean(err**2)):.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cp-bench localization", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="roundabout")
    ap.add_argument("--seed", type=int, default=1, help="tune on 1; never on the scored seeds 11-13")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds")
    ap.add_argument("--noise", default="1,2", help="localization sigma list, m")
    ap.add_argument(
        "--variants", default="live,live+prioryaw+q0.3", help=f"comma list of cp-eval variants ({', '.join(VARIANTS)})"
    )
    a = ap.parse_args(argv)
    from sim_bridge.evaluate.cli import build_parser, eval_params

    noises = [float(x) for x in a.noise.split(",")]
    variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    flags = ["--scenario", a.scenario, "--seed", str(a.seed), "--duration", str(a.duration)]
    params = eval_params(build_parser().parse_args([*flags, "--noise", a.noise, "--configs", "cp6", "--no-progress"]))
    params.variants = tuple(variants)
    state, _egos, _ = prepare(params, None, None)
    rms, q, n = motion_residual(state.world)
    print(f"cp-bench localization: {a.scenario}, seed {a.seed}, {a.duration:g} s, cp6 agents")
    print(f"centre motion model residual: {rms:.3f} m rms per {state.world.step_s:g} s step over {n} steps ")
    print(f"  = process noise {q:.3f} m/sqrt(s) per axis")
    bands = "  ".join(f"age {lo}-{hi if hi < 10**9 else '':<4}" for lo, hi in AGE_BANDS)
    for sigma in noises:
        print(f"\nσ {sigma:g} m: pose error rms m (ideal: mean of the reports so far), by steps since first fused")
        print(f"{'variant':24s} {bands}")
        for v in variants:
            err, age = pose_errors(state.world, params, state.views[(sigma, False)], v)
            print(_row(v, err, age, sigma))
    return 0
