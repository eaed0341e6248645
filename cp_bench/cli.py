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
"""

from __future__ import annotations

import sys
from collections.abc import Callable

from cp_schemas.cli import entry_point

# Each benchmark's module is imported only when it runs (a plain import inside its runner), so
# one with a missing part cannot break the others, and cp-bench fusion pins its thread pools
# before numpy loads.


def _fusion(argv: list[str]) -> int:
    from . import fusion

    return fusion.main(["fusion", *argv])


def _bus(argv: list[str]) -> int:
    from . import bus

    return bus.main(argv)


def _signing(argv: list[str]) -> int:
    from . import signing

    return signing.main(argv)


def _sim(argv: list[str]) -> int:
    from . import sim

    return sim.main(argv)


def _mcap(argv: list[str]) -> int:
    from . import mcap

    return mcap.main(argv)


def _eval(argv: list[str]) -> int:
    from . import eval_jobs

    return eval_jobs.main(argv)


def _etsi(argv: list[str]) -> int:
    from . import etsi

    return etsi.main(argv)


def _grids(argv: list[str]) -> int:
    from . import grids

    return grids.main(argv)


def _e2e(argv: list[str]) -> int:
    from . import e2e

    return e2e.main(argv)


def _eval_memory(argv: list[str]) -> int:
    from . import eval_memory

    return eval_memory.main(argv)


def _release(argv: list[str]) -> int:
    from . import release

    return release.main(argv)


def _localization(argv: list[str]) -> int:
    from . import localization

    return localization.main(argv)


BENCHMARKS: dict[str, Callable[[list[str]], int]] = {
    "fusion": _fusion,
    "bus": _bus,
    "signing": _signing,
    "sim": _sim,
    "mcap": _mcap,
    "eval": _eval,
    "etsi": _etsi,
    "grids": _grids,
    "e2e": _e2e,
    "eval-memory": _eval_memory,
    "release": _release,
    "localization": _localization,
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
    sys.argv = [f"cp-bench {argv[0]}", *argv[1:]]
    return int(BENCHMARKS[argv[0]](argv[1:]) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
