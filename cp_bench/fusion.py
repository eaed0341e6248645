"""``cp-bench``: benchmarks of cp-hybrid, one subcommand each.

Add a subcommand by adding one entry to ``SUBCOMMANDS``: name -> ``Subcommand(help, configure,
run)``; ``configure(parser)`` adds its arguments, ``run(args)`` returns the exit code.

``cp-bench fusion [--quick] [--threads 1 2]``: time per fusion step of the core, split by step
(localize, fov, fuse, track, reliability), for agents × grid sizes at 0.2 m cells, on synthetic
scenes (agents spread over the area, 30 objects each, 50 m range, 360° sensors), with 1 thread
and, with ``--threads``, each other count (each in a child process whose numpy/BLAS threads
match; OpenCV's own threads stay off, the core splits its work itself), and the speed-up; with
``--baseline GITREF`` the same cases with the core of that revision, and the ratios; then the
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
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from cp_fusion_server.core import (  # noqa: E402
    VISIBLE_FREE,
    VISIBLE_OCCUPIED,
    AgentInput,
    FusionConfig,
    FusionCore,
    GridSpec,
    Sensor,
    compute_view,
    rasterize_boxes,
)
from cp_fusion_server.presets import paper_config  # noqa: E402
from cp_fusion_server.view_workers import ViewWorkers  # noqa: E402

STEPS = ("localize", "fov", "fuse", "track", "reliability")


@dataclass(frozen=True)
class Subcommand:
    help: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


# ---------------------------------------------------------------------------------------------
# synthetic scenes
# ---------------------------------------------------------------------------------------------
def synthetic_scene(
    spec: GridSpec,
    n_agents: int,
    n_objects: int = 30,
    sensor_range: float = 50.0,
    seed: int = 0,
    t_ns: int = 0,
    noise: float = 0.05,
) -> list[AgentInput]:
    """Agents spread over the area; each reports the world vehicles (other agents included)
    within range, nearest first, at most ``n_objects``, with small position noise. The world
    holds about ``n_objects`` vehicles per sensor disk (at least the agents themselves)."""
    rng = np.random.default_rng(seed)
    xmin, ymin, xmax, ymax = spec.extent
    area = (xmax - xmin) * (ymax - ymin)
    disk = min(math.pi * sensor_range**2, area)
    n_world = max(n_agents + 1, int(math.ceil(n_objects * area / disk)) + 1)
    xy = rng.uniform([xmin + 2, ymin + 2], [xmax - 2, ymax - 2], size=(n_world, 2))
    yaw = rng.uniform(-math.pi, math.pi, n_world)
    speed = rng.uniform(0, 12, n_world)
    world = np.column_stack(
        [
            xy,
            speed * np.cos(yaw),
            speed * np.sin(yaw),
            yaw,
            np.full(n_world, 4.5),
            np.full(n_world, 1.8),
            np.ones(n_world),
        ]
    )
    agents = []
    for k in range(n_agents):
        d = np.hypot(world[:, 0] - world[k, 0], world[:, 1] - world[k, 1])
        d[k] = np.inf
        near = np.argsort(d)[:n_objects]
        near = near[d[near] <= sensor_range]
        obj = world[near].copy()
        obj[:, :2] += rng.normal(0, noise, (len(obj), 2))
        agents.append(
            AgentInput(
                station_id=k + 1,
                t_ns=t_ns,
                x=float(world[k, 0] + rng.normal(0, noise)),
                y=float(world[k, 1] + rng.normal(0, noise)),
                yaw=float(world[k, 4]),
                vx=float(world[k, 2]),
                vy=float(world[k, 3]),
                yaw_rate=0.0,
                pos_std=0.1,
                yaw_std=0.01,
                sensors=[(2 * math.pi, sensor_range, 0.0, 0.0, 0.0)],
                objects=obj,
            )
        )
    return agents


def _advance(agents: list[AgentInput], dt_s: float) -> list[AgentInput]:
    out = []
    for a in agents:
        o = a.objects.copy()
        o[:, 0] += o[:, 2] * dt_s
        o[:, 1] += o[:, 3] * dt_s
        out.append(
            AgentInput(
                a.station_id,
                a.t_ns + int(dt_s * 1e9),
                a.x + a.vx * dt_s,
                a.y + a.vy * dt_s,
                a.yaw,
                a.vx,
                a.vy,
                a.yaw_rate,
                a.pos_std,
                a.yaw_std,
                a.length,
                a.width,
                a.sensors,
                o,
            )
        )
    return out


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
        agents = _advance(agents, 0.1)
        t += 100_000_000
    return {k: min(v) for k, v in samples.items()} | {"total_median": statistics.median(samples["total"])}


def paired_steps(
    n_agents: int, n_cells: int, steps: int, seed: int, mode: str, config: str, workers: tuple[int, int]
) -> dict[str, float]:
    """Two cores, with ``workers[0]`` and ``workers[1]`` view workers, stepping in turn (which
    goes first alternates) on the same inputs: both see the machine's drift alike, so the median
    of the per-pair ratios holds on a shared machine where separate runs differ by 30 %. The
    first two pairs (warm-up, the workers' start) are left out."""
    spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=n_cells, height=n_cells)
    pools = [ViewWorkers(w) if w else None for w in workers]
    cores = [FusionCore(bench_config(spec, seed, mode, config), views_fn=p) for p in pools]
    agents = synthetic_scene(spec, n_agents, seed=seed)
    times: list[list[float]] = [[], []]
    try:
        for i in range(steps + 2):
            for c in (0, 1) if i % 2 else (1, 0):
                out = cores[c].step(agents[0].t_ns if agents else 0, agents)
                if i >= 2:
                    times[c].append(out.timing["total"])
            agents = _advance(agents, 0.1)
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
    }


# ---------------------------------------------------------------------------------------------
# reference: per-ray Bresenham in pure Python
# ---------------------------------------------------------------------------------------------
def reference_fov(spec: GridSpec, x: float, y: float, sensor_range: float, boxes: np.ndarray) -> np.ndarray:
    """Straightforward FoV: cast one ray per angle bin with Bresenham, cell by cell, in Python."""
    occ = rasterize_boxes(spec, boxes)
    out = np.zeros(spec.shape, dtype=np.uint8)
    r0, c0 = (int(v) for v in spec.world_to_cell(x, y))
    radius = int(math.ceil(sensor_range / spec.resolution))
    n_rays = int(math.ceil(2 * math.pi * radius))
    h, w = spec.shape
    occl = occ.tolist()
    lab = out.tolist()
    for i in range(n_rays):
        a = -math.pi + (i + 0.5) * 2 * math.pi / n_rays
        r1 = r0 + int(round(radius * math.sin(a)))
        c1 = c0 + int(round(radius * math.cos(a)))
        dr, dc = abs(r1 - r0), abs(c1 - c0)
        sr, sc = (1 if r1 > r0 else -1), (1 if c1 > c0 else -1)
        err = dc - dr
        r, c = r0, c0
        while True:
            if not (0 <= r < h and 0 <= c < w) or (r - r0) ** 2 + (c - c0) ** 2 > radius * radius:
                break
            if occl[r][c]:
                lab[r][c] = VISIBLE_OCCUPIED
                break
            if lab[r][c] == 0:
                lab[r][c] = VISIBLE_FREE
            if r == r1 and c == c1:
                break
            e2 = 2 * err
            if e2 > -dr:
                err -= dr
                c += sc
            if e2 < dc:
                err += dc
                r += sr
    return np.array(lab, dtype=np.uint8)


def compare_reference(seed: int = 0) -> dict[str, float]:
    """Time the reference and the core's FoV on one agent (500² grid, 30 objects, 50 m)."""
    spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=500, height=500)
    agent = synthetic_scene(spec, 1, seed=seed)[0]
    boxes = agent.objects[:, [0, 1, 4, 5, 6]]
    t_ref = math.inf
    for _ in range(2):  # minimum of runs: the least disturbed on a shared machine
        t0 = time.perf_counter()
        ref = reference_fov(spec, agent.x, agent.y, 50.0, boxes)
        t_ref = min(t_ref, time.perf_counter() - t0)
    sensors = [Sensor(2 * math.pi, 50.0)]
    pose = np.array([agent.x, agent.y, agent.yaw])
    compute_view(spec, 1, pose, sensors, boxes)  # warm the polar table cache
    t_core = math.inf
    for _ in range(20):
        t0 = time.perf_counter()
        view = compute_view(spec, 1, pose, sensors, boxes)
        t_core = min(t_core, time.perf_counter() - t0)
    lab = view.full_labels(spec)
    # free space is comparable; the core also marks claimed (possibly hidden) footprints occupied
    union = (ref == VISIBLE_FREE) | (lab == VISIBLE_FREE)
    agree = float(
        np.count_nonzero((ref == VISIBLE_FREE) & (lab == VISIBLE_FREE)) / max(int(np.count_nonzero(union)), 1)
    )
    return {"reference_s": t_ref, "core_s": t_core, "speedup": t_ref / t_core, "visible_agreement": agree}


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


def _print_targets(results: dict[tuple[int, int], dict[str, float]], label: str) -> None:
    for (k, n), limit in (((6, 500), 10.0), ((100, 1000), 50.0), ((100, 500), 100.0)):
        if (k, n) in results:
            ms = results[(k, n)]["total"] * 1e3
            verdict = "MET" if ms <= limit else "MISSED"
            print(f"target {k} agents on {n}²{label}: {ms:.2f} ms (<= {limit:.0f} ms) {verdict}")


def compare_pair_tables(seed: int = 0) -> dict:
    """The agent-vs-agent disagreement table of one dense step (100 agents on 500²) both exact
    ways: the per-pair expansion (the previous release's only way) and the matrix product."""
    from cp_fusion_server.core.bayes import count_labels
    from cp_fusion_server.core.reliability import conflict_entries, cooccurrence, pairwise_table

    spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=500, height=500)
    out = FusionCore(paper_config(spec, seed=seed)).step(0, synthetic_scene(spec, 100, seed=seed))
    found = conflict_entries(out.views, count_labels(spec, out.views))
    assert found is not None, "the dense scene has conflict cells"
    cr, _cc, cell, agent, is_o = found
    k, n_c = len(out.views), len(cr)
    n_f = np.bincount(cell[~is_o], minlength=n_c)
    t_ref = t_core = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        order = np.argsort(cell[~is_o], kind="stable")
        f_start = np.concatenate([[0], np.cumsum(n_f)])
        ref = pairwise_table(agent[is_o], cell[is_o], agent[~is_o][order], f_start, n_f, k)
        t_ref = min(t_ref, time.perf_counter() - t0)
        t0 = time.perf_counter()
        (mine,) = cooccurrence(agent[~is_o], cell[~is_o], k, n_c, (agent[is_o], cell[is_o]))
        t_core = min(t_core, time.perf_counter() - t0)
    pairs = int(n_f[cell[is_o]].sum())
    return {
        "reference_s": t_ref,
        "core_s": t_core,
        "speedup": t_ref / t_core,
        "pairs": pairs,
        "identical": bool(np.array_equal(ref, mine)),
    }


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
