"""numpy arrays <-> foxglove.Grid-compatible messages (one place for the byte layout)."""

from __future__ import annotations

import base64

import numpy as np

from . import models
from .geometry.grid import GridSpec

_DTYPE = {
    models.NumericType.UINT8: np.uint8,
    models.NumericType.INT8: np.int8,
    models.NumericType.UINT16: np.uint16,
    models.NumericType.INT16: np.int16,
    models.NumericType.UINT32: np.uint32,
    models.NumericType.INT32: np.int32,
    models.NumericType.FLOAT32: np.float32,
    models.NumericType.FLOAT64: np.float64,
}
_NUMERIC = {np.dtype(v): k for k, v in _DTYPE.items()}


def grid_from_array(
    array: np.ndarray,
    *,
    field: str,
    origin_x: float,
    origin_y: float,
    resolution: float,
    stamp_ns: int,
    frame_id: str = "map",
) -> models.FoxgloveGrid:
    """One-field grid. ``array[row, col]``: row along +y from ``origin_y``, col along +x."""
    a = np.ascontiguousarray(array)
    if a.ndim != 2:
        raise ValueError(f"grid array must be 2-D, got shape {a.shape}")
    ntype = _NUMERIC.get(a.dtype)
    if ntype is None:
        raise ValueError(f"unsupported grid dtype {a.dtype}")
    a = a.astype(a.dtype.newbyteorder("<"), copy=False)
    rows, cols = a.shape
    cell = a.dtype.itemsize
    return models.FoxgloveGrid(
        timestamp=models.Time.from_ns(stamp_ns),
        frame_id=frame_id,
        pose=models.Pose(position=models.Vector3(x=origin_x, y=origin_y)),
        column_count=cols,
        cell_size=models.Vector2(x=resolution, y=resolution),
        row_stride=cols * cell,
        cell_stride=cell,
        fields=[models.PackedElementField(name=field, offset=0, type=ntype)],
        data=base64.b64encode(a.tobytes()).decode("ascii"),
    )


def array_from_grid(grid: models.FoxgloveGrid, field: str | None = None) -> np.ndarray:
    """The named field (default: the first) as a 2-D array [row, col]."""
    f = grid.fields[0] if field is None else next((x for x in grid.fields if x.name == field), None)
    if f is None:
        raise KeyError(f"grid has no field {field!r}; fields: {[x.name for x in grid.fields]}")
    dtype = np.dtype(_DTYPE[f.type]).newbyteorder("<")
    raw = np.frombuffer(grid.raw(), dtype=np.uint8)
    rows = raw.size // grid.row_stride
    cells = raw.reshape(rows, grid.row_stride)[:, : grid.column_count * grid.cell_stride]
    cells = cells.reshape(rows, grid.column_count, grid.cell_stride)[:, :, f.offset : f.offset + dtype.itemsize]
    return np.ascontiguousarray(cells).view(dtype).reshape(rows, grid.column_count).astype(dtype.newbyteorder("="))


def spec_of_grid(grid: models.FoxgloveGrid) -> GridSpec:
    """The GridSpec a foxglove.Grid-layout message covers (its inverse is ``grid_from_array``)."""
    return GridSpec(origin_x=grid.pose.position.x, origin_y=grid.pose.position.y,
                    resolution=grid.cell_size.x, width=grid.column_count, height=grid.row_count)
