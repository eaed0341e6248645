"""numpy arrays <-> foxglove.Grid-compatible messages: the one place for the byte layout.

A grid on the wire is a ``FoxgloveGrid``: foxglove.Grid's fields plus ``encoding``,
which names how ``data`` is packed (``GridEncoding``):

* quantization ``probability_u8``: a probability ``p`` in [0, 1] is sent as the uint8
  ``q = round(p * 254)`` and read back as ``q / 254``. 254 levels (not 255) so that the prior
  0.5 is exact (q = 127) and a mostly-unknown grid is one repeated byte. The error bound is
  ``|read - p| <= 1/508`` (``PROBABILITY_U8_BOUND``), well inside the uncertainty band (0.1)
  and the occupied/free decision thresholds, and uniform over [0, 1].
* compression ``zstd``: the cells are one zstd frame (level ``ZSTD_LEVEL``); decompression
  is bounded by ``raw_bytes``, itself bounded by the grid-size limit, so a hostile frame
  cannot blow up memory.

``grid_from_array`` packs, ``array_from_grid`` unpacks (and dequantises), ``stored_array``
returns the cells as stored (for bit-exact comparisons), ``spec_of_grid`` the grid's geometry.
"""

from __future__ import annotations

import base64
import binascii
from typing import Annotated, Literal

import numpy as np
import zstandard
from pydantic import Field, PrivateAttr, model_validator

from .geometry.grid import GridSpec
from .grid_layout import NUMERIC_SIZE, NumericType, PackedElementField, Pose, Time, Vector2, Vector3
from .strict import MAX_GRID_CELLS, Strict

_DTYPE = {
    NumericType.UINT8: np.uint8,
    NumericType.INT8: np.int8,
    NumericType.UINT16: np.uint16,
    NumericType.INT16: np.int16,
    NumericType.UINT32: np.uint32,
    NumericType.INT32: np.int32,
    NumericType.FLOAT32: np.float32,
    NumericType.FLOAT64: np.float64,
}
_NUMERIC = {np.dtype(v): k for k, v in _DTYPE.items()}

Quantization = Literal["none", "probability_u8"]
Compression = Literal["none", "zstd"]

PROBABILITY_U8_LEVELS = 254
PROBABILITY_U8_BOUND = 0.5 / PROBABILITY_U8_LEVELS
"""Largest |dequantised - original| of ``probability_u8`` (1/508 ≈ 0.00197)."""
ZSTD_LEVEL = 3
"""zstd's default: ~1 ms for a 1000² uint8 grid; higher levels gain little on these grids."""

ENCODINGS: dict[str, tuple[Quantization, Compression]] = {
    "float32": ("none", "none"),
    "float32+zstd": ("none", "zstd"),
    "u8": ("probability_u8", "none"),
    "u8+zstd": ("probability_u8", "zstd"),
}
"""User-facing names of the fused grid's encodings (``cp-fusion --grid-encoding``)."""


class GridEncoding(Strict):
    """How a grid's ``data`` is packed, named in every grid message.

    Part of contract version 2, as a field with defaults: a grid without it reads as
    ``none``/``none``, the plain foxglove.Grid layout. A build that predates it rejects a grid
    carrying it (``unknown_field:grid.encoding``, besides the version) rather than misreading
    the bytes.

    * ``quantization``: ``none`` -- every field holds its values as its ``type`` says;
      ``probability_u8`` -- the one field is uint8 ``q`` in 0..254 and stands for the
      probability ``q / 254`` (0.5 is exact; the bound is ``cp_schemas.grids.PROBABILITY_U8_BOUND``).
    * ``compression``: ``none`` -- ``data`` is base64 of the cells (exactly foxglove.Grid);
      ``zstd`` -- ``data`` is base64 of one zstd frame of the cells, ``raw_bytes`` long.
    """

    quantization: Literal["none", "probability_u8"] = "none"
    compression: Literal["none", "zstd"] = "none"
    raw_bytes: Annotated[
        int, Field(ge=0, le=MAX_GRID_CELLS * 8, description="size of the cells after decompression (zstd only)")
    ] = 0


class FoxgloveGrid(Strict):
    """The field layout of ``foxglove.Grid`` (JSON encoding: data is base64), plus how the data
    is packed (``encoding``; with the defaults the message is exactly a foxglove.Grid).

    Row 0 is at the grid pose's origin and rows grow along +y; columns along +x. The layout
    fields (strides, field types) always describe the cells after decompression.
    Validation unpacks the data (``cp_schemas.grids``), so a corrupt or oversized payload is
    rejected at the codec, never later in a consumer.
    """

    timestamp: Time
    frame_id: Annotated[str, Field(max_length=128)] = "map"
    pose: Pose = Field(default_factory=Pose)
    column_count: Annotated[int, Field(ge=1, le=4096)]
    cell_size: Vector2
    row_stride: Annotated[int, Field(ge=1)]
    cell_stride: Annotated[int, Field(ge=1, le=1024)]
    fields: list[PackedElementField] = Field(min_length=1, max_length=16)
    data: str = Field(description="base64 of row-major cell data (zstd-compressed when encoding says so)")
    encoding: GridEncoding = Field(default_factory=GridEncoding)
    _cells: bytes = PrivateAttr(b"")

    @model_validator(mode="after")
    def _layout(self) -> FoxgloveGrid:
        if self.row_stride < self.column_count * self.cell_stride:
            raise ValueError("row_stride smaller than column_count * cell_stride")
        for f in self.fields:
            if f.offset + NUMERIC_SIZE.get(f.type, 1) > self.cell_stride:
                raise ValueError(f"field {f.name!r} does not fit in cell_stride")
        # base64 length: 4 chars per 3 bytes; reject before decoding anything huge.
        max_bytes = MAX_GRID_CELLS * self.cell_stride
        if len(self.data) > (max_bytes * 4) // 3 + 4:
            raise ValueError("grid data too large")
        self._cells = unpack_cells(self, max_bytes)
        return self

    @property
    def row_count(self) -> int:
        return len(self._cells) // self.row_stride

    def raw(self) -> bytes:
        """The cells, decompressed (row-major, ``row_stride`` bytes per row)."""
        return self._cells


def quantize(array: np.ndarray, quantization: Quantization) -> np.ndarray:
    """The stored cell values of ``array`` under ``quantization`` (deterministic)."""
    if quantization == "none":
        return array
    if quantization == "probability_u8":
        # round(clip(p, 0, 1) · 254) in one scratch array: the product clipped to [0, 254] is
        # the same number (float multiplication is monotonic and exact at 0 and 1), and
        # in-place passes cost a quarter of the four temporaries (2.0 -> 0.44 ms on 608×1008)
        levels = np.float32(PROBABILITY_U8_LEVELS)
        scratch = np.multiply(np.asarray(array, dtype=np.float32), levels)
        np.clip(scratch, 0.0, levels, out=scratch)
        np.rint(scratch, out=scratch)
        q: np.ndarray = scratch.astype(np.uint8)
        return q
    raise ValueError(f"unknown grid quantization {quantization!r}")


def dequantize(cells: np.ndarray, quantization: Quantization) -> np.ndarray:
    if quantization == "none":
        return cells
    if quantization == "probability_u8":
        return cells.astype(np.float32) / np.float32(PROBABILITY_U8_LEVELS)
    raise ValueError(f"unknown grid quantization {quantization!r}")


def grid_from_array(
    array: np.ndarray,
    *,
    field: str,
    origin_x: float,
    origin_y: float,
    resolution: float,
    stamp_ns: int,
    frame_id: str = "map",
    quantization: Quantization = "none",
    compression: Compression = "none",
) -> FoxgloveGrid:
    """One-field grid. ``array[row, col]``: row along +y from ``origin_y``, col along +x.

    With ``quantization="probability_u8"`` the array is a probability (floats in [0, 1]).
    """
    a = np.ascontiguousarray(quantize(array, quantization))
    if a.ndim != 2:
        raise ValueError(f"grid array must be 2-D, got shape {a.shape}")
    ntype = _NUMERIC.get(a.dtype)
    if ntype is None:
        raise ValueError(f"unsupported grid dtype {a.dtype}")
    a = a.astype(a.dtype.newbyteorder("<"), copy=False)
    rows, cols = a.shape
    cell = a.dtype.itemsize
    raw = a.tobytes()
    packed = raw
    if compression == "zstd":
        packed = zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(raw)
    elif compression != "none":
        raise ValueError(f"unknown grid compression {compression!r}")
    return FoxgloveGrid(
        timestamp=Time.from_ns(stamp_ns),
        frame_id=frame_id,
        pose=Pose(position=Vector3(x=origin_x, y=origin_y)),
        column_count=cols,
        cell_size=Vector2(x=resolution, y=resolution),
        row_stride=cols * cell,
        cell_stride=cell,
        fields=[PackedElementField(name=field, offset=0, type=ntype)],
        data=base64.b64encode(packed).decode("ascii"),
        encoding=GridEncoding(
            quantization=quantization, compression=compression, raw_bytes=len(raw) if compression == "zstd" else 0
        ),
    )


def unpack_cells(grid: FoxgloveGrid, max_bytes: int) -> bytes:
    """The decompressed cells of ``grid``, checked against its layout. Raises ValueError
    (which the codec turns into a counted rejection) on anything inconsistent."""
    enc = grid.encoding
    try:
        packed = base64.b64decode(grid.data, validate=True)
    except (binascii.Error, ValueError) as err:
        raise ValueError(f"grid data is not base64: {err}") from None
    if enc.compression == "zstd":
        if not 0 < enc.raw_bytes <= max_bytes:
            raise ValueError(f"raw_bytes {enc.raw_bytes} outside 1..{max_bytes}")
        try:
            cells = zstandard.ZstdDecompressor().decompress(packed, max_output_size=enc.raw_bytes)
        except zstandard.ZstdError as err:
            raise ValueError(f"grid data is not a valid zstd frame: {err}") from None
        if len(cells) != enc.raw_bytes:
            raise ValueError(f"zstd frame holds {len(cells)} bytes, raw_bytes says {enc.raw_bytes}")
    else:
        if enc.raw_bytes not in (0, len(packed)):
            raise ValueError("raw_bytes set on an uncompressed grid")
        cells = packed
    if len(cells) % grid.row_stride != 0:
        raise ValueError(f"data length {len(cells)} is not a multiple of row_stride {grid.row_stride}")
    if enc.quantization == "probability_u8" and (len(grid.fields) != 1 or grid.fields[0].type != NumericType.UINT8):
        raise ValueError("probability_u8 needs exactly one uint8 field")
    return cells


def stored_array(grid: FoxgloveGrid, field: str | None = None) -> np.ndarray:
    """The named field (default: the first) as stored, a 2-D array [row, col] of its type."""
    f = grid.fields[0] if field is None else next((x for x in grid.fields if x.name == field), None)
    if f is None:
        raise KeyError(f"grid has no field {field!r}; fields: {[x.name for x in grid.fields]}")
    dtype = np.dtype(_DTYPE[f.type]).newbyteorder("<")
    raw = np.frombuffer(grid.raw(), dtype=np.uint8)
    rows = raw.size // grid.row_stride
    cells = raw.reshape(rows, grid.row_stride)[:, : grid.column_count * grid.cell_stride]
    cells = cells.reshape(rows, grid.column_count, grid.cell_stride)[:, :, f.offset : f.offset + dtype.itemsize]
    return np.ascontiguousarray(cells).view(dtype).reshape(rows, grid.column_count).astype(dtype.newbyteorder("="))


def array_from_grid(grid: FoxgloveGrid, field: str | None = None) -> np.ndarray:
    """The named field (default: the first) as values [row, col]: dequantised (a
    ``probability_u8`` grid reads as float32 probabilities), whatever the compression."""
    return dequantize(stored_array(grid, field), grid.encoding.quantization)


def spec_of_grid(grid: FoxgloveGrid) -> GridSpec:
    """The GridSpec a foxglove.Grid-layout message covers (its inverse is ``grid_from_array``)."""
    return GridSpec(
        origin_x=grid.pose.position.x,
        origin_y=grid.pose.position.y,
        resolution=grid.cell_size.x,
        width=grid.column_count,
        height=grid.row_count,
    )
