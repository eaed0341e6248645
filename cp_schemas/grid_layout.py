"""foxglove's geometry types of the wire contract: time, poses, vectors and packed fields.

The grid message built from them (``FoxgloveGrid``) and its byte layout are in ``cp_schemas.grids``.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Annotated

from pydantic import Field

from .strict import COORD, Strict, finite_field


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
    x: Annotated[float, finite_field(-COORD, COORD)]
    y: Annotated[float, finite_field(-COORD, COORD)]


class Vector3(Strict):
    x: Annotated[float, finite_field(-COORD, COORD)] = 0.0
    y: Annotated[float, finite_field(-COORD, COORD)] = 0.0
    z: Annotated[float, finite_field(-COORD, COORD)] = 0.0


class Quaternion(Strict):
    x: Annotated[float, finite_field(-1.0, 1.0)] = 0.0
    y: Annotated[float, finite_field(-1.0, 1.0)] = 0.0
    z: Annotated[float, finite_field(-1.0, 1.0)] = 0.0
    w: Annotated[float, finite_field(-1.0, 1.0)] = 1.0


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
