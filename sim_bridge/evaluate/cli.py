"""cp-eval: reproduce the paper's Table I (§IV) offline, on a SUMO scenario or a recorded log.

    cp-eval --scenario roundabout                       # 6 egos x 3 configs x 5 noise = 90
    cp-eval --quick --out /tmp/eval                      # CI: 3 configs, noise 0 and 2 m, 30 s
    cp-eval --sumocfg my/x.sumocfg --aoi-radius 80       # any scenario
    cp-eval --mcap run.mcap --scenario roundabout        # a recorded log (truth + CPMs)
    cp-eval --study --out /tmp/study                     # + every extension vs the baseline
    cp-eval --sumocfg gen:city --connected count:6 --quick   # a generated 3.4 km² map, region auto
    cp-eval --sumocfg gen:grid --sumocfg gen:spider --connected count:6 --quick  # several maps, one summary.md

Degenerate outcomes (no labelled calibration cells, fewer connected vehicles than count:N, an
ego with zero FoV, an all-unknown grid, an empty table cell) exit with status 1 and one line
naming the cause, after writing what was computed; --allow-degenerate goes on.

Runs the live server's fusion core in-process (libsumo lock-step, no bus), so it takes no bus
arguments. Writes OUT/results.json, OUT/table.md, PNG plots and one snapshot per configuration.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from cp_schemas.cli import entry_point
from cp_schemas.errors import ConfigurationError
from sim_bridge.world.aoi import Region
from sim_bridge.world.sensors import SensorConfig

from .runner import CONFIGS, STUDY, VARIANTS, EvalParams, build_world, run_evaluation
from .tables import HEAD, comparison_table, extension_table, format_table, own_footprint_table

# the shipped roundabout's evaluation setup (docs/evaluation.md explains each choice)
ROUNDABOUT_REGION = Region(0.0, 0.0, 60.0)
DEFAULT_RANGE_M = 30.0


def _floats(s: str) -> tuple[float, ...]:
    return tuple(float(x) for x in s.split(",") if x.strip())


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cp-eval",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1],
    )
    _add_run_arguments(p)
    _add_fusion_arguments(p)
    _add_mode_arguments(p)
    from .attack_eval import add_attack_arguments

    add_attack_arguments(p)
    from cp_fusion_server.server_args import add_tree_arguments

    add_tree_arguments(p, ("fusion",), print_config=False)  # cp-fusion's fusion section, same flags
    return p


def _add_run_arguments(p: argparse.ArgumentParser) -> None:
    """What is evaluated: the scenario or log, noise levels, configurations, variants, outputs."""
    src = p.add_mutually_exclusive_group()
    src.add_argument(
        "--sumocfg",
        type=Path,
        action="append",
        default=None,
        help="any SUMO config (default: the --scenario's); gen:NAME for a generated test map "
        "(python -m sim_bridge.world.mapgen --list); repeat for several scenarios",
    )
    src.add_argument("--mcap", type=Path, default=None, help="evaluate a recorded log (truth + CPMs)")
    p.add_argument("--scenario", default="roundabout", help="shipped scenario (default roundabout)")
    p.add_argument("--noise", type=_floats, default=None, help="localization σ list, m (default 0,0.5,1,1.5,2)")
    p.add_argument("--configs", default="ego,cp3,cp6", help="subset of ego,cp3,cp6")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default 120; --quick: 30)")
    p.add_argument("--seed", type=int, default=42)
    p.add_argument("--jobs", type=int, default=2, help="parallel fusion runs (processes)")
    p.add_argument("--out", type=Path, default=Path("eval-out"))
    p.add_argument(
        "--quick",
        action="store_true",
        help="CI: noise 0 and 2 m, 30 s, all configurations (--noise and --duration, if given, still apply)",
    )
    p.add_argument(
        "--extensions",
        default="",
        help=f"comma list of extra variants: {', '.join(v for v in VARIANTS if v != 'baseline')}",
    )
    p.add_argument("--study", action="store_true", help="the extension study: " + ", ".join(STUDY))


def _add_fusion_arguments(p: argparse.ArgumentParser) -> None:
    """How it is sensed, fused and scored: rates, grid, sensor, region, occluders, settling."""
    p.add_argument(
        "--fusion-hz",
        type=float,
        default=10.0,
        help="fusion rate (default 10 Hz: the live cp-fusion server's 100 ms period)",
    )
    p.add_argument("--warmup", type=float, default=5.0, help="seconds fused but not scored at the start")
    p.add_argument("--resolution", type=float, default=0.5, help="grid cell size, m")
    p.add_argument(
        "--range",
        dest="range_m",
        type=float,
        default=None,
        help=f"sensor range m (default {DEFAULT_RANGE_M:g} for the roundabout, 50 otherwise)",
    )
    p.add_argument("--fov", type=float, default=360.0, help="sensor opening angle, degrees")
    p.add_argument("--aoi-radius", type=float, default=None, help="region: disc radius m (roundabout: 60)")
    p.add_argument("--aoi-centre", type=_floats, default=None, help="region centre X,Y (default: net centre)")
    p.add_argument("--connected", default="type:connected", help="ids:a,b | type:NAME | count:N")
    p.add_argument(
        "--sensor-model",
        default="auto",
        help="forward sensor model: auto (calibrated on a separate seed, noise 0) | paper "
        "(the core default 0.9/0.1) | P11,P10",
    )
    p.add_argument(
        "--region",
        default=None,
        metavar="auto[:SIDE]|X0,Y0,X1,Y1|CX,CY,R|net",
        help="evaluated region (default: the roundabout's 60 m disc; auto elsewhere: a 200 m square "
        "where the routes are densest); truth and grids cover only the region",
    )
    p.add_argument(
        "--occluder-map",
        default=None,
        metavar="default|all|FILE",
        help="which polygon types block sight (default: buildings and walls; docs/evaluation.md)",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=None,
        help="simulated s SUMO runs before the recorded run (default 0 for the roundabout, 60 otherwise: "
        "generated and imported scenarios start empty)",
    )


def _add_mode_arguments(p: argparse.ArgumentParser) -> None:
    """Alternative runs (--calibrate, --mcap scoring), degenerate-outcome handling, output switches."""
    p.add_argument(
        "--allow-degenerate",
        action="store_true",
        help="go on (exit 0) when a check finds a degenerate outcome (see below)",
    )
    p.add_argument(
        "--calibrate",
        type=Path,
        default=None,
        metavar="OUT.json",
        help="instead of scoring: measure the calibrated evidence model's table on this run (the "
        "--scenario/--sumocfg map, --seed, --duration, one row per --noise) and write it to "
        "OUT.json, for cp-fusion --evidence calibrated --evidence-table OUT.json",
    )
    p.add_argument(
        "--evidence-table",
        type=Path,
        default=None,
        metavar="FILE",
        help="calibrated variants use this table (made on another map or seed) instead of "
        "calibrating on seed + 1000 of the evaluated map",
    )
    p.add_argument(
        "--score",
        choices=["published", "refused", "both"],
        default="both",
        help="--mcap: score the grids the server published (against the recorded truth grids), "
        "re-fuse the recorded CPMs in-process with the recorded server config, or both "
        "(and their difference)",
    )
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--no-progress", action="store_true")


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o))


def _clean(o):
    if isinstance(o, float):
        return None if not math.isfinite(o) else o
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


@entry_point("cp-eval")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.sumocfg and len(args.sumocfg) > 1:
        from .maps import run_many

        return run_many(list(sys.argv[1:] if argv is None else argv), args.sumocfg, args.out, main, HEAD)
    from .maps import resolve_sumocfg

    args.sumocfg = resolve_sumocfg(args.sumocfg[0]) if args.sumocfg else None
    return _main(args, argv)


def eval_params(args: argparse.Namespace) -> EvalParams:
    """The evaluation's parameters from the flags (ConfigurationError on a bad one)."""
    configs = tuple(c.strip() for c in args.configs.split(",") if c.strip())
    bad = [c for c in configs if c not in CONFIGS]
    if bad:
        raise ConfigurationError(f"unknown configuration(s) {bad}; use {','.join(CONFIGS)}")
    noises = args.noise or ((0.0, 2.0) if args.quick else (0.0, 0.5, 1.0, 1.5, 2.0))
    duration = args.duration if args.duration is not None else (30.0 if args.quick else 120.0)
    variants = ["baseline"]
    ext = [e.strip() for e in args.extensions.split(",") if e.strip()]
    if args.study or ext == ["all"]:
        ext = list(STUDY)
    for e in ext:
        if e not in VARIANTS:
            raise ConfigurationError(f"unknown extension {e!r}; choose from {', '.join(VARIANTS)}")
        if e not in variants:
            variants.append(e)
    roundabout = args.sumocfg is None and args.scenario == "roundabout"
    rng = args.range_m if args.range_m is not None else (DEFAULT_RANGE_M if roundabout else 50.0)
    sensor = SensorConfig(range_m=rng, fov_deg=args.fov)
    fusion_every = max(1, int(round(10.0 / args.fusion_hz)))
    from sim_bridge.world.sumo_world import scenario_sumocfg

    sumocfg = args.sumocfg
    if sumocfg is None:
        try:
            sumocfg = scenario_sumocfg(args.scenario)
        except FileNotFoundError:
            if args.mcap is None:
                raise
    from .maps import resolve_region

    region = resolve_region(args, sumocfg, ROUNDABOUT_REGION if roundabout else None, rng, args.resolution)
    settle = args.settle if args.settle is not None else (0.0 if roundabout else 60.0)
    return EvalParams(
        sumocfg=sumocfg,
        seed=args.seed,
        duration_s=duration,
        noises=tuple(noises),
        configs=configs,
        variants=tuple(variants),
        fusion_every=fusion_every,
        warmup_s=min(args.warmup, duration / 4),
        resolution=args.resolution,
        region=region,
        sensor=sensor,
        connected=args.connected,
        jobs=max(1, args.jobs),
        progress=not args.no_progress,
        occluder_map=args.occluder_map,
        settle_s=settle,
    )


def _world(args: argparse.Namespace, params: EvalParams) -> tuple:
    """(world, views or None, log info or None): a SUMO run, or the recorded log."""
    if args.mcap is None:
        from .runner import simulate

        return simulate(params), None, None
    from sim_bridge.world.aoi import net_file_of

    from .mcap_source import read_log

    tables, views, occluders, step_s, noise, log_info = read_log(args.mcap)
    params.step_length = step_s
    params.fusion_every = max(1, int(round(1.0 / (args.fusion_hz * step_s))))
    params.noises = (round(noise, 3),)
    params.variants = ("baseline",)
    params.duration_s = len(tables) * step_s
    net = net_file_of(params.sumocfg) if params.sumocfg is not None else None
    return build_world(params, tables, occluders, net), views, log_info


def _sensor_model(args: argparse.Namespace, params: EvalParams, problems: list[str]) -> dict | None:
    """Set ``params.sensor_model``; returns the calibration (auto), its problems appended."""
    from . import checks

    if args.sensor_model not in ("auto", "paper"):
        a, b = _floats(args.sensor_model)
        params.sensor_model = (a, b)
    if args.sensor_model != "auto" or args.mcap is not None:
        return None
    from .runner import calibrate_sensor_model

    calibration = calibrate_sensor_model(params)
    params.sensor_model = (calibration["p_m1_given_a1"], calibration["p_m1_given_a0"])
    found = checks.check_calibration(calibration)
    problems += found
    if found and args.allow_degenerate:
        print(f"cp-eval: {found[0]}; going on with the core's default sensor model", file=sys.stderr)
        params.sensor_model = None
    return calibration


def _fusion_section(args: argparse.Namespace) -> dict | None:
    """The ``fusion`` settings of ``--preset``/``--config``/``--fusion.*``/``--set``: under every
    variant's own (checked as cp-fusion checks them)."""
    from cp_fusion_server.config import ServerConfig
    from cp_fusion_server.server_args import check_trust_design, tree_from_args
    from cp_schemas import config_tree

    tree = tree_from_args(args)
    check_trust_design(config_tree.build(ServerConfig, tree))
    return tree.get("fusion") or None


def _main(args: argparse.Namespace, argv: list[str] | None) -> int:
    from . import checks

    t0 = time.monotonic()
    params = eval_params(args)
    params.fusion_overrides = _fusion_section(args)
    out: Path = args.out
    if args.calibrate is not None:
        return write_calibration(params, args.calibrate)
    if args.attacks:
        from .attack_eval import run_attacks

        return run_attacks(args, argv, params)
    if args.evidence_table is not None:
        from cp_fusion_server.options import load_evidence_table

        try:
            params.evidence_table = load_evidence_table(args.evidence_table)
        except ValueError as err:
            raise ConfigurationError(str(err)) from None
    if args.mcap is not None:
        return _main_log(args, argv, params, t0)
    world, views, log_info = _world(args, params)
    occ_line = checks.describe_world(world)
    problems = checks.world_problems(world, params)
    if problems and not args.allow_degenerate:
        return _partial(out, {"problems": problems, "stations": world.stations}, problems)
    calibration = _sensor_model(args, params, problems)
    if problems and not args.allow_degenerate:
        return _partial(out, {"problems": problems, "params": {"calibration": calibration}}, problems)
    res = run_evaluation(params, world=world, views=views)
    res["agents_per_config"] = checks.agents_per_config(res, world, params)
    res["occluders"] = world.occluders.classification.to_dict() if world.occluders.classification else None
    problems += checks.check_results(res)
    res["problems"] = problems
    if log_info is not None:
        res["params"]["mcap"] = log_info
    if calibration is not None:
        res["params"]["calibration"] = calibration
    _write_outputs(args, argv, res, params, occ_line, t0)
    if problems:
        print(checks.fail_line(problems), file=sys.stderr)
        return 0 if args.allow_degenerate else checks.EXIT_DEGENERATE
    return 0


def _write_outputs(
    args: argparse.Namespace, argv: list[str] | None, res: dict, params: EvalParams, occ_line: str, t0: float
) -> None:
    """OUT/table.md, the plots and OUT/results.json; the table and the peak memory printed."""
    from sim_bridge.world.sumo_world import SumoWorld

    from . import checks

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    variants = list(params.variants)
    noise_keys = [f"{n:g}" for n in params.noises]
    cmd = "cp-eval " + " ".join(sys.argv[1:] if argv is None else argv)
    md = [
        f"# cp-eval results\n\nCommand: `{cmd}`  \nWall time: {time.monotonic() - t0:.1f} s, "
        f"{res['evaluations']} evaluations ({res['fusion_runs']} distinct fusion runs), seed {params.seed}, "
        f"{params.duration_s:g} s simulated, jobs {params.jobs}, sensor model "
        f"{res['params']['sensor_model']}.\n",
        format_table(
            res["table"],
            noise_keys,
            "## AUC metrics, averaged over egos (paper Table I layout)",
            res["agents_per_config"],
        ),
        f"{occ_line}.\n" if occ_line else "",
    ]
    if res["table"]:
        md.append(own_footprint_table(res["table"], noise_keys))
    if "published" in res and "table" in res["published"]:
        pub = res["published"]["table"]
        md.append(
            format_table(
                pub,
                noise_keys,
                f"## Published grids of the live chain ({res['published']['grids']} "
                f"grids, {res['published']['scored_frames']} frames scored)",
            )
        )
        md.append(own_footprint_table(pub, noise_keys))
        if "difference" in res:
            md.append(format_table(res["difference"], noise_keys, "## Published − re-fused (cp6)"))
    if res["table"] and all(n in noise_keys for n in ("0", "1", "2")):
        md.append("## Beside the paper (0 / 1 / 2 m)\n\n" + comparison_table(res["table"]))
    for v in variants[1:]:
        md.append(format_table(res["variants"][v]["table"], noise_keys, f"## {v}: {VARIANTS[v]}"))
    if len(variants) > 1:
        md.append("## Extensions against the baseline at the highest noise\n\n" + extension_table(res, noise_keys[-1]))
    (out / "table.md").write_text("\n".join(md))
    files = []
    if not args.no_plots and res["table"]:
        from .plots import write_all

        x0, y0, x1, y1 = world_extent(res, params)
        files = write_all(res, out, (x0, y0, x1, y1))
    res["timing_s"]["total_with_outputs"] = time.monotonic() - t0
    res["peak_rss_mb"] = checks.peak_rss_mb()
    # with --jobs N the fusion runs' workers: their own peaks, and at most all at once
    res["peak_rss_total_mb"] = res["peak_rss_mb"] + sum(res.get("peak_rss_workers_mb", []))
    res["timing_s"]["cpu"] = checks.cpu_seconds() + res["timing_s"].get("cpu_workers", 0.0)
    res["timing_s"]["cpu_sumo_step"] = SumoWorld.sumo_cpu_s
    res["command"] = cmd
    res["files"] = [str(f.name) for f in files] + ["table.md", "results.json"]
    public = {k: v for k, v in res.items() if not k.startswith("_")}
    (out / "results.json").write_text(json.dumps(_clean(public), indent=1, default=_json_default))
    print((out / "table.md").read_text())
    print(
        f"cp-eval: wrote {out}/results.json, table.md and {len(files)} plots in {time.monotonic() - t0:.1f} s",
        file=sys.stderr,
    )
    print(
        f"cp-eval: peak RSS {res['peak_rss_mb']:.0f} MB, with the fusion workers at most {res['peak_rss_total_mb']:.0f} MB "
        f"(goal <= {checks.GOAL_RSS_MB:.0f} MB); CPU {res['timing_s']['cpu']:.1f} s",
        file=sys.stderr,
    )


def _partial(out: Path, partial: dict, problems: list[str]) -> int:
    """Write what is known so far (OUT/results.json) and fail with the one-line cause."""
    from . import checks

    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(_clean({"partial": True, **partial}), indent=1, default=_json_default))
    print(checks.fail_line(problems), file=sys.stderr)
    return checks.EXIT_DEGENERATE


def write_calibration(params: EvalParams, out: Path) -> int:
    """``--calibrate``: one SUMO run, one table row per noise level, written as JSON; the
    particle filters' kinematics are the shipped ones unless ``--fusion.particles.motion-model``."""
    from cp_fusion_server.core import FusionParams
    from cp_fusion_server.presets import paper_config
    from cp_schemas.config_tree import merge

    from .calibration import calibrate_evidence, calibration_source
    from .variants import base_overrides
    from .world import simulate

    t0 = time.monotonic()
    world = simulate(params)
    shipped = {"particles": {"motion_model": FusionParams().particles.motion_model}}
    cfg = paper_config(world.spec, **merge(shipped, {"seed": params.seed}, base_overrides(params)))
    table = calibrate_evidence(world, params, cfg, params.noises, calibration_source(params, cfg))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(table.model_dump_json(indent=1))
    cells = sum(map(sum, table.n_occ)) + sum(map(sum, table.n_free))
    print(
        f"cp-eval: wrote {out}: {len(table.sigmas_m)} noise rows x {2 * table.q_bins} bins, {cells} labelled cells, "
        f"map {params.sumocfg}, seed {params.seed}, sha256 {table.sha256[:16]} ({time.monotonic() - t0:.1f} s)",
        file=sys.stderr,
    )
    return 0


def world_extent(res: dict, params: EvalParams) -> tuple[float, float, float, float]:
    r = res["params"]["region"]
    if r["radius"] is not None:
        return (r["cx"] - r["radius"], r["cy"] - r["radius"], r["cx"] + r["radius"], r["cy"] + r["radius"])
    return tuple(r["rect"])


if __name__ == "__main__":
    sys.exit(main())


def _main_log(args: argparse.Namespace, argv: list[str] | None, params: EvalParams, t0: float) -> int:
    """--mcap: the published grids and/or the re-fusion of a recorded run (``logeval``)."""
    from .logeval import evaluate_log

    res = evaluate_log(params, args.mcap, args.scenario, args.fusion_hz, args.score)
    res["agents_per_config"] = None
    res["problems"] = []
    _write_outputs(args, argv, res, params, "", t0)
    return 0
