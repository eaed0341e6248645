"""``cp-bench``: benchmarks of cp-hybrid, one subcommand each.

Add a subcommand by adding one entry to ``SUBCOMMANDS``: name -> ``Subcommand(help, configure,
run)``; ``configure(parser)`` adds its arguments, ``run(args)`` returns the exit code.

``cp-bench fusion [--quick] [--threads 1 2]``: time per fusion step of the core, split by step
(localize, fov, fuse, track, reliability), for agents × grid sizes at 0.2 m cells, on synthetic
scenes (agents spread over the area, 30 objects each, 50 m range, 360° sensors), with 1 thread
and, with ``--threads``, each other count (each in a child process whose numpy/BLAS threads
match; OpenCV's own threads stay off, the core splits its work itself), and the speed-up; with
``--baseline GITREF`` the same cases with the core of that revision, and the ratios; with
``--screening`` misbehaviour screening's cost, off and on stepping in turn; then the
kernel table (``cp_bench.kernels``: each rewritten kernel against its previous way, same bits) and
two straightforward references on small cases: per-ray Bresenham in pure Python for the FoV,
and the previous per-pair expansion for the reliability checks' agent-vs-agent tables (dense case).
"""

from __future__ import annotations

import os

# one core unless told (--threads runs each count in a child process with these set to it):
# must be set before numpy / OpenCV load their thread pools
_THREADS = os.environ.get("CP_FUSION_THREADS", "1")
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_v, _THREADS)
os.environ.setdefault("CP_FUSION_THREADS", _THREADS)

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402

from cp_fusion_server.core import (  # noqa: E402
    FusionConfig,
    FusionCore,
    GridSpec,
)
from cp_fusion_server.core.screening import ScreeningConfig  # noqa: E402
from cp_fusion_server.presets import paper_config  # noqa: E402
from cp_fusion_server.view_workers import ViewWorkers  # noqa: E402
from cp_schemas.errors import ConfigurationError  # noqa: E402

from .references import compare_pair_tables, compare_reference  # noqa: E402
from .scenes import advance, synthetic_scene  # noqa: E402

STEPS = ("localize", "fov", "fuse", "track", "reliability")


@dataclass(frozen=True)
class Subcommand:
    help: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def bench_config(spec: GridSpec, seed: int, mode: str, config: str = "core") -> FusionConfig:
    """The timed configuration: ``core`` is the paper preset (the paper's method: binary
    evidence, 256 particles), ``live`` what a bare ``cp-fusion`` runs (``FusionConfig``'s defaults:
    soft evidence, centre motion, its particle count, box consensus, latency compensation) on ``spec``."""
    if config == "core":
        return paper_config(spec, seed=seed, tracking_mode=mode)
    from cp_fusion_server.config import ServerConfig

    return ServerConfig().fusion_config().model_copy(update={"grid": spec, "seed": seed, "tracking_mode": mode})


def time_fusion(
    n_agents: int,
    n_cells: int,
    steps: int,
    seed: int = 0,
    mode: str = "reset",
    config: str = "core",
    workers: ViewWorkers | None = None,
) -> dict[str, float]:
    """Seconds per step for each timing key: the minimum over ``steps`` steps after one warm-up
    step (the least-disturbed run: on a shared machine the median measures the neighbours);
    ``cpu``: this process's and the view workers' CPU time."""
    spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=n_cells, height=n_cells)
    core = FusionCore(bench_config(spec, seed, mode, config), views_fn=workers)
    agents = synthetic_scene(spec, n_agents, seed=seed)
    samples: dict[str, list[float]] = {k: [] for k in STEPS + ("total", "cpu")}
    t = 0
    for i in range(steps + 1):
        c0 = time.process_time() + (workers.cpu_s() if workers else 0.0)
        out = core.step(agents[0].t_ns if agents else t, agents)
        cpu = time.process_time() + (workers.cpu_s() if workers else 0.0) - c0
        if i:
            for k in STEPS + ("total",):
                samples[k].append(out.timing[k])
            samples["cpu"].append(cpu)
        agents = advance(agents, 0.1)
        t += 100_000_000
    return {k: min(v) for k, v in samples.items()} | {"total_median": statistics.median(samples["total"])}


def with_screening(cfg: FusionConfig, on: bool | None) -> FusionConfig:
    """``cfg`` with misbehaviour screening on (its defaults) or off; ``None``: as it is."""
    if on is None:
        return cfg
    return cfg.model_copy(update={"screening": ScreeningConfig() if on else None})


def paired_steps(
    n_agents: int,
    n_cells: int,
    steps: int,
    seed: int,
    mode: str,
    config: str,
    workers: tuple[int, int] = (0, 0),
    screening: tuple[bool | None, bool | None] = (None, None),
) -> dict[str, float]:
    """Two cores, with ``workers[0]`` and ``workers[1]`` view workers and screening as
    ``screening[0]`` / ``screening[1]`` (None: the config's own), stepping in turn (which goes
    first alternates) on the same inputs: both see the machine's drift alike, so the median of
    the per-pair ratios holds on a shared machine where separate runs differ by 30 %. The first
    two pairs (warm-up, the workers' start) are left out. ``b_excluded``: the share of the second
    core's agent-steps whose evidence screening removed."""
    spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=n_cells, height=n_cells)
    pools = [ViewWorkers(w) if w else None for w in workers]
    cores = [
        FusionCore(with_screening(bench_config(spec, seed, mode, config), s), views_fn=p)
        for p, s in zip(pools, screening)
    ]
    agents = synthetic_scene(spec, n_agents, seed=seed)
    times: list[list[float]] = [[], []]
    excluded = [0, 0]
    try:
        for i in range(steps + 2):
            for c in (0, 1) if i % 2 else (1, 0):
                out = cores[c].step(agents[0].t_ns if agents else 0, agents)
                if i >= 2:
                    times[c].append(out.timing["total"])
                    if c == 1:
                        excluded[0] += sum(r.excluded for r in out.reports)
                        excluded[1] += len(out.reports)
            agents = advance(agents, 0.1)
    finally:
        for p in pools:
            if p is not None:
                p.close()
    ratios = [a / b for a, b in zip(*times)]
    return {
        "a_median": statistics.median(times[0]),
        "a_min": min(times[0]),
        "b_median": statistics.median(times[1]),
        "b_min": min(times[1]),
        "ratio_median": statistics.median(ratios),
        "ratio_min": min(ratios),
        "ratio_max": max(ratios),
        "cost_median": statistics.median(1.0 / r for r in ratios),
        "cost_min": 1.0 / max(ratios),
        "cost_max": 1.0 / min(ratios),
        "b_excluded": excluded[0] / excluded[1] if excluded[1] else 0.0,
    }


# ---------------------------------------------------------------------------------------------
# subcommand: fusion
# ---------------------------------------------------------------------------------------------
def _configure_fusion(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="fewer steps, skip the 100-agent 1000² cell")
    p.add_argument("--steps", type=int, default=None, help="timed steps per case (default 10, quick 3)")
    p.add_argument("--agents", type=int, nargs="*", default=[1, 6, 25, 100])
    p.add_argument("--grids", type=int, nargs="*", default=[250, 500, 1000])
    p.add_argument("--mode", choices=["reset", "predict"], default="reset")
    p.add_argument(
        "--config",
        choices=["core", "live"],
        default="core",
        help="core: the paper preset (the paper's method, binary evidence, 256 particles); "
        "live: what a bare cp-fusion runs (ServerConfig's defaults)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--threads",
        type=int,
        nargs="*",
        default=[],
        help="also time with these thread counts "
        "(core.parallel + numpy/BLAS/OpenCV), each in a child process, and print the speed-ups",
    )
    p.add_argument(
        "--baseline",
        default=None,
        metavar="GITREF",
        help="also time every case with the core of this git revision (e.g. main), in child processes "
        "run as this, baseline, baseline, this (each side's minima), and print the ratios",
    )
    p.add_argument(
        "--workers",
        type=int,
        nargs="+",
        default=[0],
        metavar="N",
        help="time every case with N view-worker processes (cp-fusion --workers N; 0: none) for "
        "each N given, then the speed-up of each over the first with the two stepping in turn",
    )
    p.add_argument(
        "--screening",
        action="store_true",
        help="also time every case with misbehaviour screening off and on (the --config's other settings), "
        "the two cores stepping in turn on the same inputs, and print the cost as a ratio (on / off)",
    )
    p.add_argument("--json", default=None, help=argparse.SUPPRESS)  # a child's results, for its parent


def _fusion_table(args: argparse.Namespace, steps: int, n_workers: int) -> dict[tuple[int, int], dict[str, float]]:
    """Every case timed with ``n_workers`` view workers (started once for the table), printed."""
    head = (
        f"{'agents':>6} {'grid':>9} " + " ".join(f"{k:>11}" for k in STEPS) + f" {'total':>9} {'median':>9} {'cpu':>9}"
    )
    if len(args.workers) > 1:
        print(f"{n_workers} view worker(s):")
    print(head)
    print("-" * len(head))
    workers = ViewWorkers(n_workers) if n_workers else None
    results = {}
    try:
        for n in args.grids:
            for k in args.agents:
                if args.quick and k >= 100 and n >= 1000:
                    continue
                r = time_fusion(k, n, steps, args.seed, args.mode, args.config, workers)
                results[(k, n)] = r
                print(
                    f"{k:>6} {f'{n}x{n}':>9} "
                    + " ".join(f"{r[s] * 1e3:>11.2f}" for s in STEPS)
                    + f" {r['total'] * 1e3:>9.2f} {r['total_median'] * 1e3:>9.2f} {r['cpu'] * 1e3:>9.2f}",
                    flush=True,
                )
    finally:
        if workers is not None:
            workers.close()
    return results


def _run_fusion(args: argparse.Namespace) -> int:
    if args.screening and (args.threads or args.baseline):
        raise ConfigurationError("--screening times the cores of one process: not with --threads or --baseline")
    if args.threads or args.baseline:
        from .fusion_children import run_threads
        from .kernels import kernel_rows, print_rows

        run_threads(args)
        print_rows(kernel_rows(synthetic_scene, args.seed))
        return 0
    threads = int(os.environ["CP_FUSION_THREADS"])
    cv2.setNumThreads(1)  # the core splits its own work over threads (core.parallel): no nested pools
    steps = args.steps or (3 if args.quick else 10)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"cp-bench fusion: {args.config} config, 0.2 m cells, 50 m range, <=30 objects/agent, {threads} thread(s), "
        f"view workers {' then '.join(map(str, args.workers))}, tracking={args.mode}, "
        f"{steps} steps per case (ms; per-step columns and total: minimum over the steps, median: of the "
        f"total, cpu: process and view workers' CPU time, minimum); load average {load:.2f} on {os.cpu_count()} CPUs"
    )
    order = list(dict.fromkeys(args.workers))
    best = {n: _fusion_table(args, steps, n) for n in order}
    for n in order:
        _print_targets(best[n], f" with {n} view worker(s)" if len(order) > 1 else "")
    for n in order[1:]:
        print(
            f"speed-up with {n} view worker(s) over {order[0]}, paired: the two cores step in turn on the same "
            f"inputs, {max(steps, 6) * 2} steps each (wall ms, median and minimum; the ratio: median over the pairs)"
        )
        for k, g in best[n]:
            p = paired_steps(k, g, max(steps, 6) * 2, args.seed, args.mode, args.config, (order[0], n))
            print(
                f"  {k:>4} agents on {g}²: {p['a_median'] * 1e3:7.2f} ({p['a_min'] * 1e3:.2f}) -> "
                f"{p['b_median'] * 1e3:7.2f} ({p['b_min'] * 1e3:.2f}) ms, x{p['ratio_median']:.2f} "
                f"(pairs x{p['ratio_min']:.2f}..x{p['ratio_max']:.2f})",
                flush=True,
            )
    if args.screening:
        _print_screening_cost(args, best[order[0]], max(steps, 6) * 2, order[0])
    results = best[order[-1]]
    if args.json:
        Path(args.json).write_text(json.dumps({f"{k},{n}": r for (k, n), r in results.items()}))
        return 0
    pairs = compare_pair_tables(args.seed)
    print(
        f"agent-vs-agent table of check 2.2, 100 agents on 500² (dense): per-pair expansion (the previous way) "
        f"{pairs['reference_s'] * 1e3:.1f} ms for {pairs['pairs']:,} disagreeing pairs; BLAS product "
        f"{pairs['core_s'] * 1e3:.1f} ms; speed-up x{pairs['speedup']:.1f}; identical: {pairs['identical']}"
    )
    from .kernels import kernel_rows, print_rows

    print_rows(kernel_rows(synthetic_scene, args.seed))
    ref = compare_reference(args.seed)
    print(
        f"reference (per-ray Bresenham, pure Python), 1 agent, 50 m, 30 objects: {ref['reference_s'] * 1e3:.1f} ms; "
        f"core fov {ref['core_s'] * 1e3:.3f} ms; speed-up x{ref['speedup']:.0f}; "
        f"free-space agreement (IoU) {ref['visible_agreement'] * 100:.1f} %"
    )
    return 0


def _print_screening_cost(args: argparse.Namespace, cases: dict, steps: int, n_workers: int) -> None:
    """Screening's cost per case: off and on stepping in turn (``paired_steps``), and the ratio."""
    print(
        f"screening cost ({args.config} config, {n_workers} view worker(s)), paired: screening off and on step "
        f"in turn on the same inputs, {steps} steps each (wall ms, median and minimum; the ratio on / off: "
        f"median over the pairs; excluded: the share of agent-steps screening removed)"
    )
    for k, g in cases:
        p = paired_steps(k, g, steps, args.seed, args.mode, args.config, (n_workers, n_workers), (False, True))
        print(
            f"  {k:>4} agents on {g}²: {p['a_median'] * 1e3:7.2f} ({p['a_min'] * 1e3:.2f}) -> "
            f"{p['b_median'] * 1e3:7.2f} ({p['b_min'] * 1e3:.2f}) ms, x{p['cost_median']:.2f} "
            f"(pairs x{p['cost_min']:.2f}..x{p['cost_max']:.2f}), excluded {p['b_excluded'] * 100:.1f} %",
            flush=True,
        )


def _print_targets(results: dict[tuple[int, int], dict[str, float]], label: str) -> None:
    for (k, n), limit in (((6, 500), 10.0), ((100, 1000), 50.0), ((100, 500), 100.0)):
        if (k, n) in results:
            ms = results[(k, n)]["total"] * 1e3
            verdict = "MET" if ms <= limit else "MISSED"
            print(f"target {k} agents on {n}²{label}: {ms:.2f} ms (<= {limit:.0f} ms) {verdict}")


SUBCOMMANDS: dict[str, Subcommand] = {
    "fusion": Subcommand("time the fusion core per step", _configure_fusion, _run_fusion),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cp-bench", description="cp-hybrid benchmarks")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, cmd in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=cmd.help)
        cmd.configure(p)
        p.set_defaults(_run=cmd.run)
    args = parser.parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
