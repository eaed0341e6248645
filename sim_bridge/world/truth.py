"""Ground truth: the rasterized occupancy grid of all vehicle footprints.

GridSpec comes from the wire contract (cp_schemas/geometry/grid.py), the one definition of
the grid layout: array ``[row, col]``, row 0 at origin_y growing +y, cell (r, c) centre at
(origin_x + (c + .5) res, origin_y + (r + .5) res).
"""

from __future__ import annotations

import numpy as np

from cp_schemas.geometry.boxes import box_cells, rasterize_boxes
from cp_schemas.geometry.grid import GridSpec
from cp_schemas.geometry.polygons import rasterize_polygons

__all__ = [
    "GridSpec",
    "TruthFrames",
    "truth_grid",
    "vehicle_boxes",
    "vehicles_from_truth",
    "occluder_grid",
    "roundabout_grid_spec",
]


def vehicle_boxes(vehicles: np.ndarray) -> np.ndarray:
    """(n, 5) boxes [x, y, yaw, length, width] of a vehicle table (the fusion core's layout)."""
    return (
        np.stack([vehicles["x"], vehicles["y"], vehicles["yaw"], vehicles["length"], vehicles["width"]], axis=-1)
        .astype(float)
        .reshape(-1, 5)
    )


def truth_grid(vehicles: np.ndarray, spec: GridSpec, margin: float = 0.0) -> np.ndarray:
    """uint8 grid (height, width): 1 where a cell centre lies in some vehicle footprint.

    Uses the contract's box rasterizer (``cp_schemas.geometry.boxes``) so ground truth,
    evaluation and the fused grid share one cell rule; cv2.fillPoly would also mark cells
    whose centre is just outside an edge (about 40 % more cells for a car at 0.5 m)."""
    grid = np.zeros(spec.shape, dtype=np.uint8)
    if len(vehicles) == 0:
        return grid
    grid[rasterize_boxes(spec, vehicle_boxes(vehicles), margin)] = 1
    return grid


def occluder_grid(polygons, spec: GridSpec) -> np.ndarray:
    """uint8 grid: 1 inside the static occluder polygons (buildings are not 'occupied' by
    vehicles; evaluators usually mask them out). The fusion core's polygon rule."""
    return rasterize_polygons(spec, polygons)


def roundabout_grid_spec(resolution: float = 0.5, half_extent: float = 100.0) -> GridSpec:
    """The default evaluation grid for the shipped roundabout: a square centred on the ring."""
    return GridSpec.from_region(-half_extent, -half_extent, half_extent, half_extent, resolution)


def vehicles_from_truth(gt) -> np.ndarray:
    """A ``cp_schemas.models.GroundTruth`` message back to the vehicle table (for evaluators:
    ``truth_grid(vehicles_from_truth(msg), spec)`` is the ground-truth occupancy grid)."""
    from .state import make_vehicles

    return make_vehicles(
        [
            dict(
                id=v.vehicle_id,
                station_id=v.station_id or 0,
                x=v.x,
                y=v.y,
                yaw=v.yaw,
                vx=v.vx,
                vy=v.vy,
                length=v.length,
                width=v.width,
                connected=v.connected,
                external=v.real,
            )
            for v in gt.vehicles
        ]
    )


class TruthFrames:
    """Ground truth per step, rasterized when asked for (``frames[k]``: bool grid of the crop
    of ``spec``) and cached for the last few steps only: memory stays one grid, whatever the
    run's length or the network's size. ``occupied(k)`` and ``footprints(k, stations)`` give
    the same cells as flat indices into the crop (sorted, unique), cached per step: a few
    thousand integers per step, what evaluation counts with."""

    def __init__(self, tables: list[np.ndarray], spec: GridSpec, crop: tuple[slice, slice], keep: int = 4) -> None:
        self.tables, self.spec, self.crop, self.keep = tables, spec, crop, keep
        self.shape = (crop[0].stop - crop[0].start, crop[1].stop - crop[1].start)
        self._cache: dict[int, np.ndarray] = {}
        self._cells: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.tables)

    def __contains__(self, k: int) -> bool:
        return 0 <= k < len(self.tables)

    def __getitem__(self, k: int) -> np.ndarray:
        g = self._cache.get(k)
        if g is None:
            g = np.zeros(self.shape, dtype=bool)
            g.flat[self.occupied(k)] = True
            if len(self._cache) >= self.keep:
                self._cache.pop(next(iter(self._cache)))
            self._cache[k] = g
        return g

    def _cells_of(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(every footprint cell of step ``k`` in the crop, per vehicle: flat index, table row;
        the union: sorted unique flat indices)."""
        c = self._cells.get(k)
        if c is None:
            rows, cols, box = box_cells(self.spec, vehicle_boxes(self.tables[k]))
            (r0, r1), (c0, c1) = (self.crop[0].start, self.crop[0].stop), (self.crop[1].start, self.crop[1].stop)
            inside = (rows >= r0) & (rows < r1) & (cols >= c0) & (cols < c1)
            flat = (rows[inside] - r0).astype(np.int64) * (c1 - c0) + (cols[inside] - c0)
            c = (flat, box[inside], np.unique(flat))
            self._cells[k] = c
        return c

    def occupied(self, k: int) -> np.ndarray:
        """Flat crop indices (sorted, unique) of the cells any vehicle footprint covers at step ``k``."""
        return self._cells_of(k)[2]

    def footprints(self, k: int, stations) -> np.ndarray:
        """Flat crop indices (sorted, unique) of the footprints of connected ``stations`` at step ``k``."""
        flat, box, _ = self._cells_of(k)
        t = self.tables[k]
        rows = np.flatnonzero(np.isin(t["station_id"], np.asarray(list(stations), dtype=np.int64)) & t["connected"])
        return np.unique(flat[np.isin(box, rows)])
