"""cp-eval --attacks: per attack type, detection rate, false-positive rate over honest agents,
time to detect and grid damage with and without misbehaviour screening (``attack_runs``
declares every scoring choice). Tune on seed 1; the reported seeds are 11, 12, 13.

    cp-eval --attacks --out /tmp/attacks                    # seeds 11,12,13, every attack type
    cp-eval --attacks --attack-seeds 1 --attack-types ghost,sybil --attack-duration 20
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from cp_schemas import attacks
from cp_schemas.errors import ConfigurationError

from .attack_runs import NONE, SCREENED, UNSCREENED, AttackSetup, AttackState, attack_run, attackers_of, liars_of
from .fusion_runs import imap_runs
from .sensing import sense_views
from .world import EvalParams, simulate

__all__ = ["add_attack_arguments", "run_attacks", "ANCHOR", "TARGET"]

ANCHOR = {"detected": 0.915, "fpr": 0.03, "source": "Zhang et al., USENIX Security 2024 (occupancy + ray casting)"}
TARGET = {"detected": 0.95, "fpr": 0.02}


def add_attack_arguments(p: argparse.ArgumentParser) -> None:
    """The --attacks mode's flags."""
    g = p.add_argument_group("attacks (--attacks)")
    g.add_argument(
        "--attacks",
        action="store_true",
        help="instead of Table I: detection and damage per attack type (cp_schemas.attacks), fused by the "
        "live configuration without (--no-fusion.screening) and with screening (--fusion.screening); writes "
        "OUT/results.json and OUT/table.md",
    )
    g.add_argument("--attack-types", default=",".join(attacks.DEFAULTS), help="comma list of attack types")
    g.add_argument("--attack-seeds", default="11,12,13", help="scored seeds (tune on 1, never on these)")
    g.add_argument("--attackers", type=int, default=2, help="attackers per type and seed (one per run)")
    g.add_argument("--attack-noise", type=float, default=0.5, help="localization sigma of every agent, m")
    g.add_argument("--attack-start", type=float, default=10.0, help="simulated s at which the attacker turns")
    g.add_argument("--attack-duration", type=float, default=30.0, help="simulated s per seed (--quick: 20)")


def _setup(args: argparse.Namespace) -> tuple[AttackSetup, tuple[int, ...], float]:
    types = tuple(t.strip() for t in args.attack_types.split(",") if t.strip())
    bad = [t for t in types if t not in attacks.DEFAULTS]
    if bad or not types:
        raise ConfigurationError(f"--attack-types: unknown {bad}; choose from {', '.join(attacks.DEFAULTS)}")
    try:
        seeds = tuple(int(s) for s in args.attack_seeds.split(",") if s.strip())
    except ValueError:
        raise ConfigurationError(f"--attack-seeds must be integers, got {args.attack_seeds!r}") from None
    duration = 20.0 if args.quick else args.attack_duration
    if not seeds or args.attackers < 1 or args.attack_start >= duration - 2.0:
        raise ConfigurationError("--attacks needs seeds, --attackers >= 1 and --attack-start 2 s before the end")
    return AttackSetup(types, args.attackers, args.attack_start, args.attack_noise), seeds, duration


def run_attacks(args: argparse.Namespace, argv: list[str] | None, params: EvalParams) -> int:
    """The whole mode: every seed, every type; prints the table, writes results.json + table.md."""
    from .checks import cpu_seconds
    from .runner import Progress

    t0 = time.monotonic()
    setup, seeds, duration = _setup(args)
    per_seed = {}
    run_cpu = 0.0
    for seed in seeds:
        p = dataclasses.replace(params, seed=seed, duration_s=duration, noises=(setup.noise,), warmup_s=0.0)
        world = simulate(p)
        if len(world.stations) < 2:
            raise ConfigurationError(f"seed {seed}: {len(world.stations)} connected agents; attacks need two or more")
        chosen = attackers_of(world, p, setup.attackers)
        state = AttackState(world, p, sense_views(world, p, setup.noise), setup)
        tasks = [(t, a) for t in setup.types for a in chosen]
        bar = Progress(len(tasks) + 1, f"cp-eval attacks seed {seed}", not args.no_progress)
        _, base = attack_run(state, (NONE, None))  # first: its decisions are every attacked run's reference
        state.honest_dec = base.pop("_dec")
        runs = {(NONE, None): base}
        bar.update()
        for task, summ in imap_runs(state, tasks, max(1, args.jobs), fn=attack_run):
            runs[task] = summ
            run_cpu += summ["cpu_s"]
            bar.update()
        bar.close()
        per_seed[seed] = aggregate_seed(runs, setup, chosen, world.stations)
    res = {
        "setup": dataclasses.asdict(setup) | {"seeds": list(seeds), "duration_s": duration},
        "scenario": str(params.sumocfg),
        "anchor": ANCHOR,
        "target": TARGET,
        "per_seed": {str(s): v for s, v in per_seed.items()},
        "summary": summarise(per_seed, setup.types),
        "command": "cp-eval " + " ".join(sys.argv[1:] if argv is None else argv),
    }
    res["timing_s"] = {"wall": time.monotonic() - t0, "cpu": cpu_seconds() + (run_cpu if args.jobs > 1 else 0.0)}
    from .attack_tables import attack_markdown

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    md = attack_markdown(res)
    (out / "table.md").write_text(md)
    (out / "results.json").write_text(json.dumps(res, indent=1))
    print(md)
    print(f"cp-eval: wrote {out}/results.json and table.md in {time.monotonic() - t0:.1f} s", file=sys.stderr)
    return 0


def _rate(a: int, b: int) -> float | None:
    return a / b if b else None


def _windows(summ: dict, stations: set[int]) -> tuple[int, int, int, int]:
    """(windows, detected, effective windows, detected effective) of ``stations`` in one run."""
    eff = set(summ["effective_windows"])
    n = d = ne = de = 0
    for s, w, fused, excl in summ["windows"]:
        if s not in stations or fused == 0:
            continue
        hit = 2 * excl >= fused
        n, d = n + 1, d + hit
        if w in eff:
            ne, de = ne + 1, de + hit
    return n, d, ne, de


def aggregate_seed(runs: dict, setup: AttackSetup, chosen: list[int], stations: list[int]) -> dict:
    """One seed's figures per attack type (and the no-attack run)."""
    base = runs[(NONE, None)]
    n0, d0, _, _ = _windows(base, set(stations))
    out: dict = {"attackers": chosen, "no_attack": {"fpr": _rate(d0, n0), "windows": n0, "trust": base["trust"]}}
    out["no_attack"]["grid"] = {
        n: {"occ_recall": _rate(tp, tp + fn), "occ_precision": _rate(tp, tp + fp)}
        for n, (tp, fp, fn, _tn) in base["grid"].items()
    }
    for kind in setup.types:
        tot = np.zeros(6, dtype=np.int64)  # liar n, d, eff n, eff d, honest n, honest d
        ttd: list[float | None] = []
        dmg: dict[str, list[int]] = {}
        cells = 0
        for a in chosen:
            summ = runs[(kind, a)]
            liars, neither = liars_of(kind, a)
            honest = {s for s, *_ in summ["windows"]} - liars - neither
            tot += np.array([*_windows(summ, liars), *_windows(summ, honest)[:2]])
            ttd.append(summ["time_to_detect_s"])
            cells += summ["attacked_cells"]
            for n, v in summ["damage"].items():
                dmg[n] = [x + y for x, y in zip(dmg.get(n, [0, 0, 0]), v)]
        found = [t for t in ttd if t is not None]
        out[kind] = {
            "liar_windows": int(tot[0]),
            "detected": _rate(int(tot[1]), int(tot[0])),
            "effective_windows": int(tot[2]),
            "detected_effective": _rate(int(tot[3]), int(tot[2])),
            "honest_windows": int(tot[4]),
            "fpr": _rate(int(tot[5]), int(tot[4])),
            "time_to_detect_s": statistics.median(found) if found else None,
            "instances_detected": len(found),
            "instances": len(chosen),
            "attacked_cells": cells,
            "damage": {
                n: {"occ_recall": _rate(tp, tp + fn), "occ_precision": _rate(tp, tp + fp)}
                for n, (tp, fp, fn) in dmg.items()
            },
        }
    return out


def _spread(vals: list) -> dict | None:
    v = [x for x in vals if x is not None]
    if not v:
        return None
    return {"mean": float(np.mean(v)), "min": float(min(v)), "max": float(max(v)), "n": len(v)}


def summarise(per_seed: dict, types: tuple[str, ...]) -> dict:
    """Mean and min-max over seeds; the headline: mean over types of the detection rate, and the
    false-positive rate pooled over every attacked run's honest windows."""
    seeds = list(per_seed.values())
    out: dict = {}
    for kind in types:
        out[kind] = {
            key: _spread([s[kind][key] for s in seeds])
            for key in ("detected", "detected_effective", "fpr", "time_to_detect_s")
        }
        for cfg in ("honest", UNSCREENED, SCREENED):
            for m in ("occ_recall", "occ_precision"):
                out[kind][f"{cfg}:{m}"] = _spread([s[kind]["damage"].get(cfg, {}).get(m) for s in seeds])
    head = []
    for s in seeds:
        det = [s[k]["detected"] for k in types if s[k]["detected"] is not None]
        hn = sum(s[k]["honest_windows"] for k in types)
        hd = sum((s[k]["fpr"] or 0.0) * s[k]["honest_windows"] for k in types)
        head.append((float(np.mean(det)) if det else None, hd / hn if hn else None, s["no_attack"]["fpr"]))
    out["headline"] = {
        "detected": _spread([h[0] for h in head]),
        "fpr_attacked_runs": _spread([h[1] for h in head]),
        "fpr_no_attack": _spread([h[2] for h in head]),
    }
    return out
