"""Region sharding geometry: tiles of a map, each owned by one fusion server.

A tile is ``(xmin, ymin, xmax, ymax)`` in map metres. Its server fuses on the tile grown by
an overlap of at least the agents' sensor range, on the same cell lattice as every other tile
(edges and overlap are whole cells), so a cell inside the tile is seen by exactly the agents
that see it on a single server covering the whole map.
"""

from __future__ import annotations

import math

import numpy as np

from .. import keys
from .grid import GridSpec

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
        raise ValueError(
            f"{what} {value:g} m is not a whole number of {resolution:g} m cells (tiles must share one cell lattice)"
        )
    return n


def tile_grid_spec(tile: Tile, overlap_m: float, resolution: float) -> GridSpec:
    """The grid of a tile grown by ``overlap_m``; edges on the lattice of ``resolution``."""
    xmin, ymin, xmax, ymax = tile
    c0, r0 = _cells(xmin - overlap_m, resolution, "tile edge"), _cells(ymin - overlap_m, resolution, "tile edge")
    c1, r1 = _cells(xmax + overlap_m, resolution, "tile edge"), _cells(ymax + overlap_m, resolution, "tile edge")
    return GridSpec(
        origin_x=c0 * resolution, origin_y=r0 * resolution, resolution=resolution, width=c1 - c0, height=r1 - r0
    )


def split(extent: Tile, nx: int, ny: int) -> list[Tile]:
    """``extent`` cut into ``nx`` × ``ny`` equal tiles, row by row from (xmin, ymin)."""
    xmin, ymin, xmax, ymax = extent
    dx, dy = (xmax - xmin) / nx, (ymax - ymin) / ny
    return [
        (xmin + i * dx, ymin + j * dy, xmin + (i + 1) * dx, ymin + (j + 1) * dy) for j in range(ny) for i in range(nx)
    ]


def zones_near(tile: Tile, margin_m: float, zone_m: float) -> list[tuple[int, int]]:
    """Every zone that meets the tile grown by ``margin_m``: an agent whose sensor (range <=
    margin) can see a cell of the tile stands in one of them."""
    xmin, ymin, xmax, ymax = tile
    ix0, iy0 = keys.zone_of(xmin - margin_m, ymin - margin_m, zone_m)
    ix1, iy1 = keys.zone_of(xmax + margin_m, ymax + margin_m, zone_m)
    return [(ix, iy) for iy in range(iy0, iy1 + 1) for ix in range(ix0, ix1 + 1)]


def cpm_keyexprs(scenario: str, tile: Tile | None, overlap_m: float, zone_m: float) -> list[str]:
    """What a server subscribes to: every CPM (no tile, or no zones), or the zones near its
    tile plus every plain (not zone-routed) key, so an agent without ``--zone-m`` is never
    lost to a sharded server."""
    if tile is None or zone_m <= 0:
        return [keys.all_of(scenario, "cpm")]
    return [keys.cpm_plain_all(scenario)] + [
        keys.cpms_in_zone(scenario, z) for z in zones_near(tile, overlap_m, zone_m)
    ]


def owned_cells(spec: GridSpec, tile: Tile) -> tuple[slice, slice]:
    """The rows and columns of a region's grid that its tile covers."""
    r0 = _cells(tile[1] - spec.origin_y, spec.resolution, "tile edge")
    r1 = _cells(tile[3] - spec.origin_y, spec.resolution, "tile edge")
    c0 = _cells(tile[0] - spec.origin_x, spec.resolution, "tile edge")
    c1 = _cells(tile[2] - spec.origin_x, spec.resolution, "tile edge")
    if not (0 <= r0 < r1 <= spec.height and 0 <= c0 < c1 <= spec.width):
        raise ValueError(f"tile {tile} is not inside its grid {spec.extent}")
    return slice(r0, r1), slice(c0, c1)


def stitch(parts: list[tuple[GridSpec, Tile | None, np.ndarray]]) -> tuple[GridSpec, np.ndarray]:
    """Several regions' grids as one: each (grid spec, owned tile or None for all of it, array)
    pastes its owned cells onto a canvas covering every tile; cells no region owns are NaN.
    The grids must share one cell lattice (``tile_grid_spec`` makes them so)."""
    if not parts:
        raise ValueError("nothing to stitch")
    res = parts[0][0].resolution
    owned = [(spec, tile if tile is not None else spec.extent, a) for spec, tile, a in parts]
    if any(abs(spec.resolution - res) > 1e-12 for spec, _t, _a in owned):
        raise ValueError("grids of different resolutions cannot be stitched")
    canvas_spec = tile_grid_spec(
        (
            min(t[0] for _s, t, _a in owned),
            min(t[1] for _s, t, _a in owned),
            max(t[2] for _s, t, _a in owned),
            max(t[3] for _s, t, _a in owned),
        ),
        0.0,
        res,
    )
    canvas = np.full(canvas_spec.shape, np.nan, dtype=np.float32)
    for spec, tile, a in owned:
        rows, cols = owned_cells(spec, tile)
        dst_r, dst_c = owned_cells(canvas_spec, tile)
        canvas[dst_r, dst_c] = a[rows, cols]
    return canvas_spec, canvas
