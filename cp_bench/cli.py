"""cp-bench: every benchmark of the project behind one command.

    cp-bench fusion [--quick]   fusion core: time per step, split by step; speed-up vs a reference
    cp-bench bus [--quick]      codec throughput; end-to-end latency through a router (1/10/100 agents)
    cp-bench signing [...]      Ed25519 signing and verification per fusion step (3 outputs, 100 CPMs)
    cp-bench sim [...]          SUMO step rate with virtual sensors (6/25/100 connected vehicles)
    cp-bench mcap [...]         recorder throughput; replay timing accuracy
    cp-bench eval [...]         cp-eval's fusion runs on 1 vs N worker processes (--jobs speed-up)
    cp-bench etsi [...]         ETSI UPER codec rate; bytes per CPM JSON vs UPER; share within 1398 B
    cp-bench grids [...]        grid bytes on the wire and recording size: today's layout vs compact
    cp-bench e2e [...]          N agents -> router -> 1/2/4 fusion shards: CPM age in grids, jitter, bytes, CPU, drops
    cp-bench eval-memory [--quick]  cp-eval peak RSS and time: 3.4 km² generated map vs the roundabout
    cp-bench localization [...]  motion model residual and the fused agents' pose error by age (tuning seed)
    cp-bench release [...]      the release tables of docs/evaluation.md: live chain + in-process, seeds 11-13

Each prints its figures; docs/benchmarks.md records them with the command that printed them.
Benchmarks are imported lazily so one with a missing part cannot break the others.
"""

from __future__ import annotations

import importlib
import sys

from cp_schemas.cli import entry_point

BENCHMARKS: dict[str, tuple[str, str, list[str]]] = {
    # name: (module, function taking argv, argv prefix)
    "fusion": ("cp_fusion_server.bench", "main", ["fusion"]),
    "bus": ("cp_schemas.bench_bus", "main", []),
    "signing": ("cp_schemas.bench_signing", "main", []),
    "sim": ("sim_bridge.world.bench", "main", []),
    "mcap": ("sim_bridge.mcap_io.bench", "main", []),
    "eval": ("sim_bridge.evaluate.bench", "main", []),
    "etsi": ("sim_bridge.etsi_bench", "main", []),
    "grids": ("sim_bridge.mcap_io.bench_grids", "main", []),
    "e2e": ("cp_fusion_server.bench_e2e", "main", []),
    "eval-memory": ("sim_bridge.evaluate.bench_memory", "main", []),
    "release": ("sim_bridge.evaluate.release", "main", []),
    "localization": ("sim_bridge.evaluate.bench_localization", "main", []),
}


@entry_point("cp-bench")
def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in BENCHMARKS:
        print(__doc__.strip())
        if argv and argv[0] not in ("-h", "--help"):
            print(f"\ncp-bench: unknown benchmark {argv[0]!r}", file=sys.stderr)
            return 2
        return 0
    module, func, prefix = BENCHMARKS[argv[0]]
    fn = getattr(importlib.import_module(module), func)
    sys.argv = [f"cp-bench {argv[0]}", *argv[1:]]
    return int(fn(prefix + argv[1:]) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
