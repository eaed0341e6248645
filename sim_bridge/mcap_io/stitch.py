"""Stitch the tiles of a sharded run into one grid per step (``cp-log stitch``).

Each shard's fused grid names the tile it owns (``header.tile``) and the step it fused
(``header.generation_time_ns``: with ``cp-fusion --fusion-stamp sim-step``, the default, the
simulator step, the same stamp on every shard). For every step that *every* tiled region of
the log published, this pastes each region's tile of that step's grid onto one canvas and
writes it as one ``FusedGrid`` of region ``stitched`` (with its Foxglove visual) into a new
log. Tiles of different steps are never mixed: a step that misses a tile (a shard that was
not up yet, lost the grid, or stamped its grids otherwise) is dropped and counted, never
filled with unknown cells, since an unknown cell would read as one no agent sees. Regions
without a tile (an unsharded server beside the shards) take no part and are named.

Two passes over the log: the first reads only the grid headers (which regions have tiles),
the second keeps at most the steps still waiting for a tile, so memory stays bounded.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from cp_schemas import codec, grids, keys, models
from cp_schemas.geometry import tiles

from . import reader
from .writer import LogWriter

REGION = "stitched"
MAX_WAITING = 256
"""Steps held while waiting for a tile; beyond it the oldest is given up (dropped, counted)."""


@dataclass
class StitchReport:
    """What ``stitch_log`` did: grids written, and every grid or step it left out, with why."""

    written: int = 0
    regions: dict[str, list[str]] = field(default_factory=dict)  # scenario -> tiled regions
    untiled: set[str] = field(default_factory=set)  # regions without a tile: not stitched
    incomplete: int = 0  # steps dropped: at least one tile missing
    missing: Counter[str] = field(default_factory=Counter)  # region -> steps it did not publish
    repeated: int = 0  # a region's second grid for a step it had published (the first one counts)
    late: int = 0  # a tile for a step already given up (dropped before it came)

    def lines(self) -> list[str]:
        tiled = ", ".join(f"{s}: {'+'.join(r)}" for s, r in sorted(self.regions.items()))
        out = [f"{self.written} stitched grids, one per step with every tile ({tiled or 'no tiled region'})"]
        if self.incomplete:
            miss = ", ".join(f"{r} {n}" for r, n in sorted(self.missing.items()))
            out.append(f"{self.incomplete} steps dropped: a tile missing (steps missed per region: {miss})")
            if not self.written:
                out.append(
                    "no step has every tile: were the shards run with --fusion-stamp sim-step (the "
                    "default), so that their grids carry the simulator step's stamp?"
                )
        if self.repeated or self.late:
            out.append(
                f"{self.repeated} repeated grids of a step (the first used), {self.late} tiles after their step was dropped"
            )
        if self.untiled:
            out.append(f"not stitched, no tile: region {', '.join(sorted(self.untiled))}")
        return out


def _grid_key(topic: str) -> tuple[str, str] | None:
    try:
        k = keys.parse(topic)
    except keys.KeyError_:
        return None
    return (k.scenario, k.ident) if k.kind == "grid" and k.ident else None


def tiled_regions(src: str | os.PathLike) -> tuple[dict[str, list[str]], set[str]]:
    """Pass one: per scenario the regions whose grids name a tile, and the regions without.
    Reads only the raw grid messages' headers (their cells are not decoded)."""
    from mcap.records import Channel, Message

    topics: dict[int, tuple[str, str]] = {}
    tiled: dict[str, set[str]] = {}
    untiled: set[str] = set()
    for rec in reader.iter_records(src):
        if isinstance(rec, Channel) and not rec.topic.startswith(reader.registry.VIZ_PREFIX):
            sr = _grid_key(rec.topic)
            if sr is not None and sr[1] != REGION:
                topics[rec.id] = sr
        elif isinstance(rec, Message) and rec.channel_id in topics:
            scenario, region = topics[rec.channel_id]
            try:
                tile = json.loads(rec.data)["header"].get("tile")
            except (ValueError, KeyError, TypeError, AttributeError):
                continue  # not a grid message: pass two skips it too
            if tile:
                tiled.setdefault(scenario, set()).add(region)
            else:
                untiled.add(region)
    return {s: sorted(r) for s, r in tiled.items()}, untiled - {r for rs in tiled.values() for r in rs}


def _stitched(parts: dict[str, tuple], stamp: int, seq: int, encoding: str) -> models.FusedGrid:
    """One step's tiles (region -> (spec, tile, probability, message)) as one grid."""
    ordered = [parts[r] for r in sorted(parts)]
    spec, canvas = tiles.stitch([(sp, t, a) for sp, t, a, _m in ordered])
    canvas = np.where(np.isnan(canvas), np.float32(0.5), canvas)  # inside the tiles' hull, owned by none
    q, c = grids.ENCODINGS[encoding]
    agents = sorted({a for *_x, m in ordered for a in m.header.agents})
    return models.FusedGrid(
        header=models.RegionHeader(
            region=REGION, generation_time_ns=stamp, seq=seq % 2**32, agents=agents[: models.MAX_AGENTS]
        ),
        grid=grids.grid_from_array(
            canvas,
            field="occupancy",
            origin_x=spec.origin_x,
            origin_y=spec.origin_y,
            resolution=spec.resolution,
            stamp_ns=stamp,
            quantization=q,
            compression=c,
        ),
        tracking=ordered[-1][3].tracking,
    )


class _Steps:
    """Pass two's state: the steps waiting for tiles, per scenario, and when to give one up."""

    def __init__(self, regions: dict[str, list[str]], report: StitchReport) -> None:
        self.regions, self.report = regions, report
        self.waiting: dict[tuple[str, int], dict[str, tuple]] = {}
        self.newest: dict[tuple[str, str], int] = {}  # (scenario, region) -> its latest stamp
        self.closed: dict[tuple[str, int], set[str]] = {}  # steps written or dropped: their regions

    def add(self, scenario: str, region: str, stamp: int, part: tuple) -> list[tuple[str, int, dict]]:
        """Take one tile; returns the steps it completes (at most one) to write."""
        step = (scenario, stamp)
        had = self.closed[step] if step in self.closed else self.waiting.get(step, {})
        if region in had:  # the same step again (a republished grid): the first one counts
            self.report.repeated += 1
            return []
        if step in self.closed:
            self.report.late += 1
            return []
        parts = self.waiting.setdefault(step, {})
        parts[region] = part
        self.newest[(scenario, region)] = max(stamp, self.newest.get((scenario, region), stamp))
        done = []
        if len(parts) == len(self.regions[scenario]):
            done.append((scenario, stamp, self.waiting.pop(step)))
            self.closed[step] = set(parts)
        self._give_up(scenario)
        return done

    def _give_up(self, scenario: str) -> None:
        """Drop the steps that cannot complete: every region they lack has moved past them (a
        shard publishes its steps in order), or too many steps are waiting."""
        for step in sorted(self.waiting):
            s, stamp = step
            lacking = [r for r in self.regions[s] if r not in self.waiting[step]]
            past = s == scenario and all(self.newest.get((s, r), stamp) > stamp for r in lacking)
            if past or len(self.waiting) > MAX_WAITING:
                self.drop(step)

    def drop(self, step: tuple[str, int]) -> None:
        parts = self.waiting.pop(step)
        self.closed[step] = set(parts)
        self.report.incomplete += 1
        self.report.missing.update(r for r in self.regions[step[0]] if r not in parts)


def stitch_log(src: str | os.PathLike, dst: str | os.PathLike, encoding: str = "u8+zstd") -> StitchReport:
    """Write one stitched grid per step of ``src`` that every tiled region published into ``dst``."""
    report = StitchReport()
    report.regions, report.untiled = tiled_regions(src)
    steps = _Steps(report.regions, report)
    with LogWriter(dst) as w:
        for key, msg, log_time, _pt in reader.iter_models(src, keys=["cp/*/grid/*"]):
            if not isinstance(msg, models.FusedGrid) or not msg.header.tile:
                continue
            scenario, region = _grid_key(key) or ("", "")
            if region not in report.regions.get(scenario, ()):
                continue
            stamp = msg.header.generation_time_ns
            part = (grids.spec_of_grid(msg.grid), tuple(msg.header.tile), grids.array_from_grid(msg.grid), msg)
            for s, t, parts in steps.add(scenario, region, stamp, part):
                out = _stitched(parts, t, report.written, encoding)
                w.record(keys.grid(s, REGION), codec.encode(out), log_time)
                report.written += 1
        for step in sorted(steps.waiting):  # the end of the log: what is still waiting lacks a tile
            steps.drop(step)
    return report
