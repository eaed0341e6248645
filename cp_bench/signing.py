"""Signing benchmark: what Ed25519 signatures (``signing``) cost a fusion step.

    cp-bench signing [--grid-size N] [--agents N] [--step-ms MS] [--repeat N] [--incompressible]

Times, on one core, signing and verifying the three outputs of one fusion step (grid,
uncertainty map, report of ``--agents`` agents: real models; the grid and map ``N`` x ``N`` uint8 +
zstd, cells like a fused grid's: the prior with a free disc and 100 cars, a few kB as on the wire;
``--incompressible``: random cells, the largest payload a grid can have) and verifying
``--agents`` signed CPMs of 30 objects (what signing agents would add; cp-fusion does not verify
CPM signatures), and sets them against ``--step-ms``, the time of a 100-agent step (default
78.5 ms: ``cp-bench fusion --agents 6 100 --grids 500 1000 --workers 0 1 --steps 10`` in
docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from cp_schemas import codec, grids, keys, models, signing

from .bus import sample_cpm


def _cells(n: int, rng: np.random.Generator, incompressible: bool) -> np.ndarray:
    if incompressible:
        return rng.random((n, n))
    a = np.full((n, n), 0.5)
    yy, xx = np.mgrid[:n, :n]
    a[(yy - n / 2) ** 2 + (xx - n / 2) ** 2 < (n / 5) ** 2] = 0.05
    for y, x in rng.integers(0, n - 10, size=(100, 2)):
        a[y : y + 9, x : x + 4] = 0.95
    return a


def _outputs(n: int, agents: int, incompressible: bool) -> list[tuple[str, bytes]]:
    rng = np.random.default_rng(1)
    t = time.time_ns()
    header = models.RegionHeader(generation_time_ns=t, seq=1, agents=list(range(1, agents + 1)))

    def grid(field: str) -> models.FoxgloveGrid:
        return grids.grid_from_array(
            _cells(n, rng, incompressible),
            field=field,
            origin_x=-n / 4,
            origin_y=-n / 4,
            resolution=0.5,
            stamp_ns=t,
            quantization="probability_u8",
            compression="zstd",
        )

    fused = models.FusedGrid(header=header, grid=grid("occupancy"))
    unc = models.UncertaintyMap(header=header, grid=grid("uncertainty"), band=0.2, uncertain_fraction=0.5)
    report = models.ReliabilityReport(
        header=header,
        agents=[
            models.AgentReliability(station_id=i, position_std_m=0.3, localization_reliable=True)
            for i in range(1, agents + 1)
        ],
    )
    s = "bench"
    return [
        (keys.grid(s), codec.encode(fused)),
        (keys.uncertainty(s), codec.encode(unc)),
        (keys.reliability(s), codec.encode(report)),
    ]


def _time(fn: Callable[[], object], repeat: int) -> float:
    """Best of ``repeat`` runs of ``fn``, in ms."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="cp-bench signing", description=__doc__.split("\n\n")[0])
    p.add_argument("--grid-size", type=int, default=1000, help="cells per side of the grid and the map")
    p.add_argument("--agents", type=int, default=100, help="agents in the report; signed CPMs verified")
    p.add_argument("--step-ms", type=float, default=78.5, help="the fusion step the cost is set against")
    p.add_argument("--repeat", type=int, default=20, help="runs of each measurement (the best is kept)")
    p.add_argument("--incompressible", action="store_true", help="random grid cells: the largest payloads")
    args = p.parse_args(argv)
    key = Ed25519PrivateKey.generate()
    signer, verifier = signing.Signer(key), signing.Verifier([key.public_key()])
    outs = _outputs(args.grid_size, args.agents, args.incompressible)
    atts = [signer.attachment(k, b) for k, b in outs]
    cpms = [(keys.cpm("bench", i), codec.encode(sample_cpm(i, 1))) for i in range(1, args.agents + 1)]
    cpm_atts = [signer.attachment(k, b) for k, b in cpms]
    sign_ms = _time(lambda: [signer.attachment(k, b) for k, b in outs], args.repeat)
    verify_ms = _time(lambda: [verifier.check(k, b, a) for (k, b), a in zip(outs, atts, strict=True)], args.repeat)
    cpm_ms = _time(lambda: [verifier.check(k, b, a) for (k, b), a in zip(cpms, cpm_atts, strict=True)], args.repeat)

    def share(ms: float) -> str:
        return f"{ms:7.3f} ms  ({100 * ms / args.step_ms:5.2f} % of a {args.step_ms} ms step)"

    print(
        f"outputs of one step ({args.grid_size}² cells): "
        + ", ".join(f"{k.split('/')[2]} {len(b) / 1e3:.1f} kB" for k, b in outs)
    )
    print(f"cp-fusion signs the 3 outputs:       {share(sign_ms)}")
    print(f"a consumer verifies the 3 outputs:   {share(verify_ms)}")
    print(f"verifying {args.agents} signed CPMs (not done): {share(cpm_ms)}")
    verdict = "met" if sign_ms <= 0.05 * args.step_ms else "missed"
    print(f"cp-fusion's signing cost: {100 * sign_ms / args.step_ms:.2f} % of the step (goal <= 5 %: {verdict})")
    return 0
