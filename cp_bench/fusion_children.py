"""``cp-bench fusion --threads N`` / ``--baseline GITREF``: the cases timed in child processes,
one per thread count (numpy/BLAS/OpenCV fix their threads at start), and with the core of
another git revision, and the ratios."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path


def _child(args: argparse.Namespace, threads: int, code: Path | None = None) -> dict:
    """The cases timed in a child process with ``threads`` threads (numpy/BLAS/OpenCV fixed at
    its start), with this code or the tree at ``code``."""
    with tempfile.NamedTemporaryFile(suffix=".json") as f:
        argv = [sys.executable, "-m", _bench_module(code), "fusion", "--json", f.name, "--mode", args.mode]
        argv += ["--seed", str(args.seed), "--agents", *map(str, args.agents), "--grids", *map(str, args.grids)]
        argv += ["--quick"] if args.quick else []
        argv += ["--steps", str(args.steps)] if args.steps else []
        argv += ["--config", args.config] if args.config != "core" else []  # older revisions know only core
        env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
        env["CP_FUSION_THREADS"] = str(threads)
        if code is not None:
            env["PYTHONPATH"] = str(code)
            print(f"(baseline: the core of {args.baseline} from {code})", flush=True)
        # in the tree's directory: ``-m`` puts the working directory first on sys.path
        subprocess.run(argv, env=env, check=True, cwd=code)
        print()
        out: dict = json.loads(Path(f.name).read_text())
        return out


def _bench_module(code: Path | None) -> str:
    """The fusion benchmark of this code, or of the tree at ``code``: revisions before the
    benchmarks moved to ``cp_bench`` kept it in ``cp_fusion_server.bench``."""
    if code is None or (code / "cp_bench" / "fusion.py").exists():
        return "cp_bench.fusion"
    return "cp_fusion_server.bench"


def _baseline_tree(ref: str, into: Path) -> Path:
    """``cp_fusion_server``, ``cp_schemas`` and (where the revision has it) ``cp_bench`` of git
    revision ``ref`` of this checkout: the baseline is timed by its own benchmark."""
    repo = Path(__file__).resolve().parents[1]
    parts = ["cp_fusion_server", "cp_schemas"]
    archive = subprocess.run(["git", "-C", str(repo), "archive", ref, *parts, "cp_bench"], capture_output=True)
    if archive.returncode:  # a revision before cp_bench
        archive = subprocess.run(["git", "-C", str(repo), "archive", ref, *parts], capture_output=True, check=False)
    if archive.returncode:
        raise SystemExit(f"cp-bench fusion: --baseline {ref}: {archive.stderr.decode().strip()}")
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into


def _min_of(a: dict, b: dict) -> dict:
    """Per case and figure, the smaller of two runs' (the less disturbed)."""
    return {case: {k: min(v, b[case][k]) for k, v in r.items()} for case, r in a.items()}


def run_threads(args: argparse.Namespace) -> int:
    """Each thread count in a child process; with ``--baseline``, each also with the baseline
    core (runs in the order new, old, old, new, each side's minima kept), and the ratios."""
    counts = sorted({1, *args.threads})
    totals: dict[int, dict] = {}
    base: dict[int, dict] = {}
    with tempfile.TemporaryDirectory(prefix="cp-bench-baseline-") as tmp:
        tree = _baseline_tree(args.baseline, Path(tmp)) if args.baseline else None
        for n in counts:
            totals[n] = _child(args, n)
            if tree is not None:  # A B B A: both sides see the load drift alike; each keeps its minima
                base[n] = _min_of(_child(args, n, tree), _child(args, n, tree))
                totals[n] = _min_of(totals[n], _child(args, n))
    for n in counts[1:]:
        print(f"speed-up with {n} threads over 1 (total, minimum over the steps; cpu = process CPU time):")
        for case, r in totals[n].items():
            one = totals[1][case]
            k, g = case.split(",")
            print(
                f"  {k:>4} agents on {g}²: {one['total'] * 1e3:7.2f} -> {r['total'] * 1e3:7.2f} ms "
                f"(x{one['total'] / r['total']:.2f}; cpu {r['cpu'] * 1e3:.1f} ms)"
            )
    for n in base:
        print(f"this core against {args.baseline}, {n} thread(s) (total and cpu, minimum over the steps):")
        for case, r in totals[n].items():
            b = base[n][case]
            k, g = case.split(",")
            print(
                f"  {k:>4} agents on {g}²: {b['total'] * 1e3:7.2f} -> {r['total'] * 1e3:7.2f} ms "
                f"(x{b['total'] / r['total']:.2f}); cpu {b['cpu'] * 1e3:.1f} -> {r['cpu'] * 1e3:.1f} ms "
                f"(x{b['cpu'] / r['cpu']:.2f})"
            )
    return 0
