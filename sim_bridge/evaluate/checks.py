"""Degenerate evaluation outcomes are errors, not tables of "–".

Each check returns one line per problem that names the cause and the flag that fixes it;
``cp-eval`` writes what it has (partial results), prints the first line and exits non-zero
(``EXIT_DEGENERATE``) unless ``--allow-degenerate`` is given. The checks:

* ``empty_aoi``: the region holds no drivable, unoccluded cell;
* ``calibration``: the sensor-model calibration labelled no occupied or no free cell (both
  probabilities would be clipped to 0.001 and every cell would stay at p = 0.5);
* ``count``: ``--connected count:N`` but fewer than N connected vehicles in the region for
  part of the scored time;
* ``zero_fov``: an ego whose field of view covers no cell of the area of interest for its
  whole time of presence;
* ``all_unknown``: a configuration whose fused grid stayed all unknown (p = 0.5) in every
  scored frame;
* ``empty_cell``: a table cell with no data.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "EXIT_DEGENERATE",
    "fail_line",
    "describe_world",
    "world_problems",
    "check_aoi",
    "cpu_seconds",
    "peak_rss_mb",
    "check_calibration",
    "check_count",
    "check_results",
    "agents_per_config",
    "COUNT_MIN_SHARE",
]

EXIT_DEGENERATE = 1  # cp_schemas.errors: "the command ran and found a failure"
GOAL_RSS_MB = 2048.0  # the memory goal of an evaluation on a several-km² network
COUNT_MIN_SHARE = 0.9  # count:N must hold in this share of the scored frames
ALLOW = "--allow-degenerate"


def check_calibration(cal: dict) -> list[str]:
    """The automatic sensor-model calibration must have labelled cells of both kinds."""
    n = np.asarray(cal["cells"])  # [truth][label_occ]
    occ, free = int(n[1].sum()), int(n[0].sum())
    if occ and free:
        return []
    what = "occupied" if not occ else "free"
    return [
        f"calibration: no labelled {what} cells in the region over {cal['duration_s']:g} s (labelled: "
        f"{occ} occupied, {free} free); agents see no part of the area of interest: pass --region "
        f"where they drive (--region auto), check --occluder-map, or use --sensor-model paper"
    ]


def check_aoi(world) -> list[str]:
    """The area of interest must hold some drivable, unoccluded cell."""
    if int(world.aoi.sum()) > 0:
        return []
    return [
        "empty_aoi: the region holds no drivable cell that is not an occluder (region "
        f"{world.region.to_dict()}): pass --region auto or one on the roads, and check --occluder-map"
    ]


def describe_world(world) -> str:
    """Print (stderr) what the run loaded: occluders, region, connected vehicles; returns the
    occluder line."""
    import sys

    c = world.occluders.classification
    line = c.summary() if c is not None else f"occluders: {len(world.occluders)} from the log"
    print(f"cp-eval: {line}", file=sys.stderr)
    print(
        f"cp-eval: region {world.region.to_dict()}, {int(world.aoi.sum())} AOI cells, "
        f"{len(world.stations)} connected vehicles over the run",
        file=sys.stderr,
    )
    return line


def world_problems(world, p) -> list[str]:
    """The checks that need only the simulated world (before any fusion run)."""
    from .runner import fusion_steps

    steps = fusion_steps(p, len(world.tables))
    scored = np.array([(k + 1) * world.step_s >= p.warmup_s for k in steps], dtype=bool)
    return check_aoi(world) + check_count(world, p, steps, scored)


def check_count(world, p, steps: list[int], scored: np.ndarray) -> list[str]:
    """``count:N``: N connected vehicles inside the region in most scored frames."""
    from sim_bridge.world.sumo_world import parse_connected

    spec = parse_connected(p.connected)
    if spec.kind != "count" or not world.stations:
        return []
    n_in = np.zeros(len(steps), dtype=int)
    for s in world.stations:
        n_in += world.in_region[s][steps]
    n_in = n_in[scored]
    if len(n_in) == 0:
        return []
    share = float(np.mean(n_in >= spec.count))
    if share >= COUNT_MIN_SHARE:
        return []
    most = int(n_in.max())
    return [
        f"count: --connected count:{spec.count} asked, but only {most} connected vehicle"
        f"{'s exist' if most != 1 else ' exists'} in the region at most (median {int(np.median(n_in))}, {spec.count} in {share:.0%} of the scored "
        f"time): use --connected count:{int(np.median(n_in)) or 1}, a busier --region, or a longer --settle"
    ]


def agents_per_config(res: dict, world, p) -> dict[str, float]:
    """Mean number of agents fused per scored frame, per configuration (what the table names)."""
    from .runner import fusion_steps

    steps = fusion_steps(p, len(world.tables))
    times = np.array([(k + 1) * world.step_s for k in steps])
    scored = times >= p.warmup_s
    out: dict[str, list[float]] = {}
    for r in res["per_evaluation"]:
        if r["variant"] != p.variants[0] or r["noise"] != p.noises[0]:
            continue
        sel = np.array([bool(world.in_region[r["ego"]][k]) for k in steps]) & scored
        if not sel.any():
            continue
        n = np.sum([_on_grid(world, m)[steps] for m in r["members"]], axis=0)
        out.setdefault(r["config"], []).append(float(np.mean(n[sel])))
    return {c: float(np.mean(v)) for c, v in out.items()}


def _on_grid(world, station: int) -> np.ndarray:
    """Per step: the station is present and on the fusion grid (fuse_run fuses every present
    member, but only these can label a cell of the grid)."""
    gx0, gy0, gx1, gy1 = world.spec.extent
    x = np.nan_to_num(world.pos[station][:, 0], nan=np.inf)
    y = np.nan_to_num(world.pos[station][:, 1], nan=np.inf)
    return world.present[station] & (x >= gx0) & (x < gx1) & (y >= gy0) & (y < gy1)


def check_results(res: dict) -> list[str]:
    """Zero-FoV egos, all-unknown configurations and empty table cells of a finished run."""
    lines = []
    rows = [r for r in res["per_evaluation"] if r["variant"] == next(iter(res["variants"]))]
    for r in rows:
        if r["config"] == "ego" and r["frames"] > 0 and (r["fov"] is None or r["fov"] == 0.0):
            lines.append(
                f"zero_fov: ego {r['ego']} sees no cell of the area of interest in any of its "
                f"{r['frames']} frames (noise {r['noise']:g} m): its sight is blocked or it drives outside "
                "the road surface; check --occluder-map and --region"
            )
    for r in rows:
        if r["frames"] > 0 and r.get("unknown") is not None and r["unknown"] >= 1.0 - 1e-9:
            lines.append(
                f"all_unknown: {r['config']} with ego {r['ego']} (noise {r['noise']:g} m) left every "
                "cell at p = 0.5 in every frame: check --sensor-model and --occluder-map"
            )
            break
    for v, d in res["variants"].items():
        for cfg, by_noise in d["table"].items():
            for n, cell in by_noise.items():
                empty = [m for m, x in cell.items() if x is None or (isinstance(x, float) and not math.isfinite(x))]
                if empty:
                    lines.append(
                        f"empty_cell: {v} / {cfg} / {n} m has no data for {', '.join(empty)} (no ego "
                        "in the region after the warm-up): pass --region auto, a longer --duration or "
                        "a shorter --warmup"
                    )
    return lines


def fail_line(problems: list[str]) -> str:
    more = f" (+{len(problems) - 1} more in results.json)" if len(problems) > 1 else ""
    return f"cp-eval: {problems[0]}{more}; {ALLOW} to continue anyway"


def peak_rss_mb() -> float:
    """Peak resident memory of this process and its waited-for children, MB."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, kids) / 1024.0


def cpu_seconds() -> float:
    """User + system CPU time of this process and its waited-for children, s (a figure a
    shared machine's other load does not inflate, unlike wall time)."""
    import resource

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime
