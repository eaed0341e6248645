"""Grid geometry: the one place that maps world metres to grid cells.

Layout (docs/CONTRIBUTING-LAYOUT.md): arrays are indexed ``[row, col]``; row is the y index
(row 0 at ``origin_y``, growing +y), col is the x index. Cell (r, c) has its centre at
``(origin_x + (c + 0.5) * res, origin_y + (r + 0.5) * res)``. Every other module goes through
these helpers so that the convention cannot drift.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class GridSpec(BaseModel):
    """An axis-aligned occupancy grid in the local map frame (ENU metres).

    Frozen (and hashable) so that caches keyed on it stay valid.
    """

    model_config = ConfigDict(frozen=True)

    origin_x: float = Field(description="x of the grid's lower-left corner, metres")
    origin_y: float = Field(description="y of the grid's lower-left corner, metres")
    resolution: float = Field(gt=0, description="cell edge length, metres")
    width: int = Field(gt=0, description="number of columns (x direction)")
    height: int = Field(gt=0, description="number of rows (y direction)")

    def __init__(self, *args: float, **kwargs: float) -> None:
        """Also positional, in the documented order: ``GridSpec(origin_x, origin_y, resolution,
        width, height)`` (CONTRIBUTING-LAYOUT.md writes it so)."""
        names = ("origin_x", "origin_y", "resolution", "width", "height")
        if len(args) > len(names):
            raise TypeError("GridSpec takes at most 5 positional arguments")
        kwargs.update(zip(names, args))
        super().__init__(**kwargs)

    @classmethod
    def from_region(cls, xmin: float, ymin: float, xmax: float, ymax: float, res: float) -> GridSpec:
        """Smallest grid of cells of size ``res`` that covers the rectangle (rounded up)."""
        if xmax <= xmin or ymax <= ymin:
            raise ValueError("empty region")
        width = int(math.ceil((xmax - xmin) / res - 1e-9))
        height = int(math.ceil((ymax - ymin) / res - 1e-9))
        return cls(origin_x=xmin, origin_y=ymin, resolution=res, width=width, height=height)

    @property
    def shape(self) -> tuple[int, int]:
        """Array shape ``(height, width)`` of every grid of this spec."""
        return (self.height, self.width)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` in metres."""
        return (
            self.origin_x,
            self.origin_y,
            self.origin_x + self.width * self.resolution,
            self.origin_y + self.height * self.resolution,
        )

    def world_to_cell(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Integer ``(row, col)`` of the cell containing each point (may lie outside the grid)."""
        col = np.floor((np.asarray(x, dtype=np.float64) - self.origin_x) / self.resolution).astype(np.int64)
        row = np.floor((np.asarray(y, dtype=np.float64) - self.origin_y) / self.resolution).astype(np.int64)
        return row, col

    def world_to_cell_float(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Continuous ``(row, col)`` coordinates where cell centres sit at integers."""
        col = (np.asarray(x, dtype=np.float64) - self.origin_x) / self.resolution - 0.5
        row = (np.asarray(y, dtype=np.float64) - self.origin_y) / self.resolution - 0.5
        return row, col

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """``(xs, ys)``: x of every column centre (width,) and y of every row centre (height,)."""
        xs = self.origin_x + (np.arange(self.width) + 0.5) * self.resolution
        ys = self.origin_y + (np.arange(self.height) + 0.5) * self.resolution
        return xs, ys

    def cell_centre(self, row: np.ndarray | int, col: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """World ``(x, y)`` of the centre of cell(s) ``(row, col)``."""
        x = self.origin_x + (np.asarray(col, dtype=np.float64) + 0.5) * self.resolution
        y = self.origin_y + (np.asarray(row, dtype=np.float64) + 0.5) * self.resolution
        return x, y

    def inside(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        """Boolean mask of the cells that lie on the grid."""
        row = np.asarray(row)
        col = np.asarray(col)
        return (row >= 0) & (row < self.height) & (col >= 0) & (col < self.width)
