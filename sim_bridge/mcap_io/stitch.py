"""Stitch the tiles of a sharded run into one grid per step (``cp-log stitch``).

Each region's fused grid names the tile it owns (``header.tile``); the tiles of a run cover
the map without gaps and their cells agree bit for bit with one server's. For every fused
grid in the log, this writes the latest grid of every region, each cut to its tile, as one
``FusedGrid`` of region ``stitched`` (with its Foxglove visual) into a new log, in order.
"""

from __future__ import annotations

import os

import numpy as np

from cp_schemas import codec, grids, keys, models
from cp_schemas.geometry import tiles

from . import reader
from .writer import LogWriter

REGION = "stitched"


def stitch_log(src: str | os.PathLike, dst: str | os.PathLike, encoding: str = "u8+zstd") -> int:
    """Write the stitched grids of ``src`` into ``dst``; returns how many were written."""
    latest: dict[tuple[str, str], tuple] = {}
    written = 0
    with LogWriter(dst) as w:
        for key, msg, log_time, _pt in reader.iter_models(src):
            if not isinstance(msg, models.FusedGrid) or msg.header.region == REGION:
                continue
            scenario = keys.parse(key).scenario
            tile = tuple(msg.header.tile) if msg.header.tile else None
            prob = grids.array_from_grid(msg.grid, "occupancy")
            latest[(scenario, msg.header.region)] = (grids.spec_of_grid(msg.grid), tile, prob, msg)
            parts = [v for (s, _r), v in sorted(latest.items()) if s == scenario]
            spec, canvas = tiles.stitch([(sp, t, a) for sp, t, a, _m in parts])
            canvas = np.where(np.isnan(canvas), np.float32(0.5), canvas)  # no region owns it: unknown
            q, c = grids.ENCODINGS[encoding]
            agents = sorted({a for *_x, m in parts for a in m.header.agents})
            out = models.FusedGrid(
                header=models.RegionHeader(
                    region=REGION,
                    generation_time_ns=msg.header.generation_time_ns,
                    seq=written % 2**32,
                    agents=agents[: models.MAX_AGENTS],
                ),
                grid=grids.grid_from_array(
                    canvas,
                    field="occupancy",
                    origin_x=spec.origin_x,
                    origin_y=spec.origin_y,
                    resolution=spec.resolution,
                    stamp_ns=msg.header.generation_time_ns,
                    quantization=q,
                    compression=c,
                ),
                tracking=msg.tracking,
            )
            w.record(keys.grid(scenario, REGION), codec.encode(out), log_time)
            written += 1
    return written
