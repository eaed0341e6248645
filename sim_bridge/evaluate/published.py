"""Scoring what the live chain published: the recorded ``FusedGrid``s against the recorded
``TruthGrid``s of the same steps (``cp-eval --mcap LOG``, the default ``--score published``).

This is what a user of the live system gets, timing and all: the grid the server computed at
its fusion time with the CPMs it had (delays, jitter, losses, stale agents), compared with the
ground truth of the simulation step nearest that fusion time (within half a step; a grid with
no truth step that near is not scored). Everything else is the evaluator's one protocol: the
same region, area of interest and cell rule as the in-process evaluation, the same AUC over
each ego's time of presence, with and without the fused agents' own footprints.

What differs, and is declared: the published grid carries no joint-FoV mask, so a cell counts
as *seen* when its published probability is not exactly 0.5 (an unobserved cell keeps the
prior 0.5 exactly; a seen cell whose evidence cancels exactly is unseen here, it is *unknown*
in-process: both are excluded from the four scores).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cp_schemas import grids, models
from cp_schemas.errors import NothingToScore
from cp_schemas.geometry.grid import GridSpec
from sim_bridge.mcap_io.reader import iter_models

from .fusion_runs import confusion_row
from .metrics import COUNT_KEYS
from .world import World, fusion_steps

__all__ = ["published_counts", "read_published", "recorded_config"]


def read_published(
    path: str | Path,
    scenario: str,
    region: str = "main",
) -> tuple[list[models.FusedGrid], dict[int, tuple[int, np.ndarray, GridSpec]]]:
    """(the region's FusedGrids in time order, truth step -> TruthGrid array) from a log."""
    fused: list[models.FusedGrid] = []
    truth: dict[int, tuple[int, np.ndarray, GridSpec]] = {}
    want = [f"cp/{scenario}/grid/{region}", f"cp/{scenario}/truthgrid"]
    for _key, m, _lt, _pt in iter_models(path, want):
        if isinstance(m, models.FusedGrid) and m.header.region == region:
            fused.append(m)
        elif isinstance(m, models.TruthGrid):
            truth[m.step] = (m.time_ns, grids.array_from_grid(m.grid).astype(bool), grids.spec_of_grid(m.grid))
    if not fused:
        raise NothingToScore(f"{path}: no fused grids on cp/{scenario}/grid/{region}: nothing published to score")
    if not truth:
        raise NothingToScore(f"{path}: no truth grids on cp/{scenario}/truthgrid (cp-sim --truth-grid-every)")
    fused.sort(key=lambda g: g.header.generation_time_ns)
    return fused, truth


def recorded_config(path: str | Path, scenario: str, region: str = "main") -> str | None:
    """The server configuration (JSON) its reliability reports carry, if any."""
    for _key, m, _lt, _pt in iter_models(path, [f"cp/{scenario}/reliability/{region}"]):
        if isinstance(m, models.ReliabilityReport) and m.config_json:
            return m.config_json
    return None


def _crop_in(spec: GridSpec, world: World) -> tuple[slice, slice]:
    """The world's AOI crop as slices of a grid of ``spec`` (same resolution, aligned cells)."""
    w = world.spec
    if abs(spec.resolution - w.resolution) > 1e-9:
        raise NothingToScore(
            f"published grid resolution {spec.resolution} m differs from the evaluation's {w.resolution} m"
        )
    dc = (w.origin_x - spec.origin_x) / w.resolution
    dr = (w.origin_y - spec.origin_y) / w.resolution
    if abs(dc - round(dc)) > 1e-6 or abs(dr - round(dr)) > 1e-6:
        raise NothingToScore(
            "published grid cells are not aligned with the evaluation grid (origin off by a fraction of a cell)"
        )
    r, c = world.crop
    rows = slice(r.start + round(dr), r.stop + round(dr))
    cols = slice(c.start + round(dc), c.stop + round(dc))
    if rows.start < 0 or cols.start < 0 or rows.stop > spec.height or cols.stop > spec.width:
        raise NothingToScore("the published grid does not cover the evaluated region: widen cp-fusion's --grid-size")
    return rows, cols


def published_counts(
    world: World,
    params,
    fused: list[models.FusedGrid],
    truth: dict[int, tuple[int, np.ndarray, GridSpec]],
    step_ns: int,
    table_steps: list[int],
) -> np.ndarray:
    """Per fusion step of ``world`` (one per ground-truth table): ``confusion_row`` of the published
    grid nearest that step's truth grid, or −1 where none is within half a step.

    Tables and truth grids are matched by their simulator step number (``table_steps[k]`` is the
    step of ``world.tables[k]``), never by position: a log may hold truth grids only every N
    steps (``cp-sim --truth-grid-every``) or miss some of either."""
    steps = fusion_steps(params, len(world.tables))
    counts = np.full((len(steps), 2 * len(COUNT_KEYS)), -1, dtype=np.int64)
    index = {k: j for j, k in enumerate(steps)}
    table_of = {s: k for k, s in enumerate(table_steps)}
    steps_sorted = [s for s in sorted(truth) if s in table_of]
    times = np.array([truth[s][0] for s in steps_sorted], dtype=np.int64)
    if not len(times):  # no truth grid of any ground-truth step: nothing is scored
        return counts
    for g in fused:
        t = g.header.generation_time_ns
        m = int(np.argmin(np.abs(times - t)))
        k = table_of[steps_sorted[m]]
        if abs(int(times[m]) - t) > step_ns // 2 or k not in index:
            continue
        spec = grids.spec_of_grid(g.grid)
        rows, cols = _crop_in(spec, world)
        prob = grids.array_from_grid(g.grid, "occupancy")[rows, cols]
        _, tgrid, tspec = truth[steps_sorted[m]]
        trows, tcols = _crop_in(tspec, world)
        seen = prob != 0.5
        own = world.truth.footprints(k, list(g.header.agents))
        truth_cells = np.flatnonzero(tgrid[trows, tcols])
        counts[index[k]] = confusion_row(prob, seen, world.aoi, truth_cells, own)
    return counts
