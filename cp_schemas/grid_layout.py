"""foxglove.Grid-compatible grid layout of the wire contract, with the grid's packing.

The cells' byte layout is read and written in one place, ``cp_schemas.grids``.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Annotated, Literal

from pydantic import Field, PrivateAttr, model_validator

from .strict import COORD, MAX_GRID_CELLS, Strict, _finite


class Time(Strict):
    """foxglove time: seconds + nanoseconds."""

    sec: Annotated[int, Field(ge=0, lt=2**32)]
    nsec: Annotated[int, Field(ge=0, lt=1_000_000_000)]

    @classmethod
    def from_ns(cls, ns: int) -> Time:
        return cls(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def to_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nsec


class Vector2(Strict):
    x: Annotated[float, _finite(-COORD, COORD)]
    y: Annotated[float, _finite(-COORD, COORD)]


class Vector3(Strict):
    x: Annotated[float, _finite(-COORD, COORD)] = 0.0
    y: Annotated[float, _finite(-COORD, COORD)] = 0.0
    z: Annotated[float, _finite(-COORD, COORD)] = 0.0


class Quaternion(Strict):
    x: Annotated[float, _finite(-1.0, 1.0)] = 0.0
    y: Annotated[float, _finite(-1.0, 1.0)] = 0.0
    z: Annotated[float, _finite(-1.0, 1.0)] = 0.0
    w: Annotated[float, _finite(-1.0, 1.0)] = 1.0


class Pose(Strict):
    position: Vector3 = Field(default_factory=Vector3)
    orientation: Quaternion = Field(default_factory=Quaternion)


class NumericType(IntEnum):
    """foxglove.NumericType."""

    UNKNOWN = 0
    UINT8 = 1
    INT8 = 2
    UINT16 = 3
    INT16 = 4
    UINT32 = 5
    INT32 = 6
    FLOAT32 = 7
    FLOAT64 = 8


NUMERIC_SIZE = {
    NumericType.UINT8: 1,
    NumericType.INT8: 1,
    NumericType.UINT16: 2,
    NumericType.INT16: 2,
    NumericType.UINT32: 4,
    NumericType.INT32: 4,
    NumericType.FLOAT32: 4,
    NumericType.FLOAT64: 8,
}


class PackedElementField(Strict):
    name: Annotated[str, Field(max_length=64)]
    offset: Annotated[int, Field(ge=0, le=1024)]
    type: NumericType


class GridEncoding(Strict):
    """How a grid's ``data`` is packed, named in every grid message.

    Added to contract version 1 as a field with defaults: a grid without it (older senders,
    older logs) reads as ``none``/``none``, the plain foxglove.Grid layout. A build that
    predates it rejects a grid carrying it as ``unknown_field:grid.encoding`` rather than
    misreading the bytes.

    * ``quantization``: ``none`` -- every field holds its values as its ``type`` says;
      ``probability_u8`` -- the one field is uint8 ``q`` in 0..254 and stands for the
      probability ``q / 254`` (0.5 is exact; the bound is ``cp_schemas.grids.PROBABILITY_U8_BOUND``).
    * ``compression``: ``none`` -- ``data`` is base64 of the cells (exactly foxglove.Grid);
      ``zstd`` -- ``data`` is base64 of one zstd frame of the cells, ``raw_bytes`` long.
    """

    quantization: Literal["none", "probability_u8"] = "none"
    compression: Literal["none", "zstd"] = "none"
    raw_bytes: Annotated[int, Field(ge=0, le=MAX_GRID_CELLS * 8,
                                    description="size of the cells after decompression (zstd only)")] = 0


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
        from . import grids  # the one place that knows the byte layout (imports this module)

        if self.row_stride < self.column_count * self.cell_stride:
            raise ValueError("row_stride smaller than column_count * cell_stride")
        for f in self.fields:
            if f.offset + NUMERIC_SIZE.get(f.type, 1) > self.cell_stride:
                raise ValueError(f"field {f.name!r} does not fit in cell_stride")
        # base64 length: 4 chars per 3 bytes; reject before decoding anything huge.
        max_bytes = MAX_GRID_CELLS * self.cell_stride
        if len(self.data) > (max_bytes * 4) // 3 + 4:
            raise ValueError("grid data too large")
        self._cells = grids.unpack_cells(self, max_bytes)
        return self

    @property
    def row_count(self) -> int:
        return len(self._cells) // self.row_stride

    def raw(self) -> bytes:
        """The cells, decompressed (row-major, ``row_stride`` bytes per row)."""
        return self._cells
