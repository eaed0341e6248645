"""The figures of a ``cp-bench e2e`` case: what it saw (``CaseResult``), its summary row and
the capacity lines. ``cp_bench.e2e`` runs the case and fills the result."""

from __future__ import annotations

import argparse
import math
import os
from dataclasses import dataclass, field

import numpy as np

from .e2e_capacity import step_cost

SATURATED = 90.0  # % of the machine's CPUs: a case above it is bounded by the CPU


@dataclass
class GridSeen:
    region: str
    recv_ns: int
    newest_age_ms: float
    oldest_age_ms: float
    inputs: int


@dataclass
class CaseResult:
    agents: int
    shards: int
    grids: list[GridSeen] = field(default_factory=list)
    cpu: dict[str, float] = field(default_factory=dict)
    sent: int = 0
    cpm_bytes: int = 0
    out_bytes: int = 0
    received: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    stale: dict[str, int] = field(default_factory=dict)
    superseded: dict[str, int] = field(default_factory=dict)
    step_ms: list[float] = field(default_factory=list)
    queue_dropped: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    publish_s: float = 0.0
    bad_grids: int = 0
    empty_grids: int = 0
    zones: dict[str, int] = field(default_factory=dict)
    expected: dict[str, int] = field(default_factory=dict)
    reports: list = field(default_factory=list)
    workers: int = 0
    stations: dict[str, set[int]] = field(default_factory=dict)  # per shard, the stations it fused


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else math.nan


def jitter_ms(res: CaseResult, period_ms: float = 100.0) -> tuple[float, float]:
    """p99 and max of |interval - period| over every shard's consecutive grids."""
    dev: list[float] = []
    for region in {g.region for g in res.grids}:
        t = np.array(sorted(g.recv_ns for g in res.grids if g.region == region), dtype=np.float64) / 1e6
        dev += list(np.abs(np.diff(t) - period_ms))
    return _pct(dev, 99), (max(dev) if dev else math.nan)


def summarize(res: CaseResult) -> dict:
    newest = [g.newest_age_ms for g in res.grids]
    oldest = [g.oldest_age_ms for g in res.grids]
    j99, jmax = jitter_ms(res)
    delivered = sum(res.received.values())
    mean_cpm = res.cpm_bytes / res.sent if res.sent else 0.0
    return {
        "agents": res.agents,
        "shards": res.shards,
        "grids": len(res.grids),
        "grid_hz_per_shard": len(res.grids) / res.seconds / res.shards if res.seconds else 0.0,
        "empty_grid_hz_per_shard": res.empty_grids / res.seconds / res.shards if res.seconds else 0.0,
        "newest_p50_ms": _pct(newest, 50),
        "newest_p99_ms": _pct(newest, 99),
        "oldest_p50_ms": _pct(oldest, 50),
        "oldest_p99_ms": _pct(oldest, 99),
        "jitter_p99_ms": j99,
        "jitter_max_ms": jmax,
        "cpm_kB_s": res.cpm_bytes / res.publish_s / 1e3 if res.publish_s else 0.0,
        "delivered_kB_s": mean_cpm * delivered / res.publish_s / 1e3 if res.publish_s else 0.0,
        "out_kB_s": res.out_bytes / res.seconds / 1e3 if res.seconds else 0.0,
        "sent": res.sent,
        "received": dict(res.received),
        "rejected": dict(res.rejected),
        "stale": dict(res.stale),
        "superseded": dict(res.superseded),
        "queue_dropped": dict(res.queue_dropped),
        "core_step_p50_ms": _pct(res.step_ms, 50),
        "core_step_p99_ms": _pct(res.step_ms, 99),
        "cpu": {k: round(v, 1) for k, v in res.cpu.items()},
        "stations": {reg: sorted(ids) for reg, ids in sorted(res.stations.items())},
        "machine_cpu_pct": sum(res.cpu.values()) / (os.cpu_count() or 1),
        "workers": res.workers,
    }


def dropped(res: CaseResult) -> dict[str, int]:
    """CPMs sent on a shard's zones that it never took in (after it settled, see ``_settle``)."""
    return {reg: exp - res.received.get(reg, 0) for reg, exp in sorted(res.expected.items())}


def print_row(s: dict, res: CaseResult) -> None:
    cpu = s["cpu"]
    fusion = [v for k, v in cpu.items() if k.startswith("fusion")]
    agents = [v for k, v in cpu.items() if k.startswith("agents")]
    machine = s["machine_cpu_pct"]
    print(
        f"| {s['agents']} | {s['shards']} | {s['workers']} | {machine:.0f}{' (saturated)' if machine >= SATURATED else ''} | "
        f"{s['grid_hz_per_shard']:.1f} ({s['empty_grid_hz_per_shard']:.1f}) | "
        f"{s['newest_p50_ms']:.0f} | "
        f"{s['newest_p99_ms']:.0f} | {s['oldest_p99_ms']:.0f} | {s['jitter_p99_ms']:.0f} | "
        f"{s['cpm_kB_s']:,.0f} | {s['delivered_kB_s']:,.0f} | {s['out_kB_s']:,.0f} | "
        f"{cpu.get('router', math.nan):.0f} | {'/'.join(f'{v:.0f}' for v in agents)} | "
        f"{'/'.join(f'{v:.0f}' for v in fusion)} | {sum(dropped(res).values())} "
        f"({sum(s['queue_dropped'].values())}) | "
        f"{sum(s['stale'].values())} | {sum(s['superseded'].values())} | "
        f"{s['core_step_p50_ms']:.0f}/{s['core_step_p99_ms']:.0f} |",
        flush=True,
    )


def print_capacity(a: argparse.Namespace, out: list[dict]) -> None:
    """Per agents × shards: shard 0's intake and step alone on a core (``cp_bench.e2e_capacity``),
    and the cores every shard at that cost would need at 10 Hz."""
    for n, shards in dict.fromkeys((s["agents"], s["shards"]) for s in out):
        c = step_cost(n, shards, a.map_m, a.resolution)
        print(
            f"capacity, {n} agents / {shards} shard(s): shard 0 is sent {c['probe_agents']} agents; alone on one core "
            f"its intake and fusion step take {c['probe_step_cpu_ms']:.0f} ms of CPU per 100 ms period, so "
            f"{shards} such shard(s) need {shards * c['probe_cores_per_shard']:.1f} cores at 10 Hz "
            f"(this machine: {os.cpu_count()}, shared with the router and the agents); wall ms of its period: "
            + ", ".join(f"{k} {c[f'probe_{k}_ms']:.0f}" for k in ("intake", "localize", "fov", "fuse", "reliability")),
            flush=True,
        )
        for s in out:
            if (s["agents"], s["shards"]) == (n, shards):
                s.update(c)
