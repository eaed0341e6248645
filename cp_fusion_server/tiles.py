"""Region sharding geometry: tiles of a map, each owned by one fusion server.

A tile is ``(xmin, ymin, xmax, ymax)`` in map metres. Its server fuses on the tile grown by
an overlap of at least the agents' sensor range, on the same cell lattice as every other tile
(edges and overlap are whole cells), so a cell inside the tile is seen by exactly the agents
that see it on a single server covering the whole map.
"""

from __future__ import annotations

import math

from .core.grid import GridSpec

Tile = tuple[float, float, float, float]


def parse_tile(text: str) -> Tile:
    """``"XMIN,YMIN,XMAX,YMAX"`` -> a tile; ValueError with the reason otherwise."""
    try:
        xmin, ymin, xmax, ymax = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"a tile is XMIN,YMIN,XMAX,YMAX in metres, got {text!r}") from None
    if not (xmax > xmin and ymax > ymin) or not all(map(math.isfinite, (xmin, ymin, xmax, ymax))):
        raise ValueError(f"empty or infinite tile {text!r}")
    return (xmin, ymin, xmax, ymax)


def _cells(value: float, resolution: float, what: str) -> int:
    n = round(value / resolution)
    if abs(n * resolution - value) > 1e-9 * max(1.0, abs(value)):
        raise ValueError(f"{what} {value:g} m is not a whole number of {resolution:g} m cells "
                         "(tiles must share one cell lattice)")
    return n


def tile_grid_spec(tile: Tile, overlap_m: float, resolution: float) -> GridSpec:
    """The grid of a tile grown by ``overlap_m``; edges on the lattice of ``resolution``."""
    xmin, ymin, xmax, ymax = tile
    c0, r0 = _cells(xmin - overlap_m, resolution, "tile edge"), _cells(ymin - overlap_m, resolution, "tile edge")
    c1, r1 = _cells(xmax + overlap_m, resolution, "tile edge"), _cells(ymax + overlap_m, resolution, "tile edge")
    return GridSpec(origin_x=c0 * resolution, origin_y=r0 * resolution, resolution=resolution,
                    width=c1 - c0, height=r1 - r0)


def split(extent: Tile, nx: int, ny: int) -> list[Tile]:
    """``extent`` cut into ``nx`` × ``ny`` equal tiles, row by row from (xmin, ymin)."""
    xmin, ymin, xmax, ymax = extent
    dx, dy = (xmax - xmin) / nx, (ymax - ymin) / ny
    return [(xmin + i * dx, ymin + j * dy, xmin + (i + 1) * dx, ymin + (j + 1) * dy)
            for j in range(ny) for i in range(nx)]
