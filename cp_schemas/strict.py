"""The base of the wire contract: bounds, constrained number types and the strict model base.

Kept apart from ``models`` so that the message families (``models``, ``grid_layout``) share one
definition of "finite and in range" without importing each other.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

PROTOCOL_VERSION = 2
"""Version of this contract. Receivers reject any other value (see ``Header``).

2: ``ObjectClass`` numbered as ETSI's classes; the scenario's WGS84 origin on ``cp/<s>/map``
(``cp_schemas.mapframe.MapFrame``); grids name their packing (``grid.encoding``), region
headers their tile, occluder points are ``{x, y}``. 1: first release (local frame only,
coarse classes)."""

MAX_OBJECTS = 255  # ETSI TS 103 324: perceived object container, at most 255 objects
MAX_SENSORS = 128  # ETSI TS 103 324: sensor information container, at most 128 sensors
MAX_VEHICLES = 5000  # ground truth: bounded so a hostile truth message cannot eat memory
MAX_OCCLUDERS = 2000
MAX_POLYGON_POINTS = 512
MAX_GRID_CELLS = 4096 * 4096
MAX_AGENTS = 1024

# Physical bounds. Wide enough for any real scene, narrow enough to catch unit mistakes
# (a longitude passed as metres, km/h passed as m/s, degrees passed as radians).
COORD = 1.0e6  # metres from the local origin
SPEED = 120.0  # m/s (432 km/h)
YAW_RATE = 20.0  # rad/s
ANGLE = 2.0 * math.pi + 1e-9


def finite_field(lo: float, hi: float, **kw: Any) -> object:
    return Field(ge=lo, le=hi, allow_inf_nan=False, **kw)


Coord = Annotated[float, finite_field(-COORD, COORD, description="metres, local ENU map frame")]
Speed = Annotated[float, finite_field(-SPEED, SPEED, description="m/s, map frame")]
Yaw = Annotated[float, finite_field(-ANGLE, ANGLE, description="radians, CCW from +x (east)")]
Std = Annotated[float, finite_field(0.0, 1.0e3, description="standard deviation, same unit as the value")]
Size = Annotated[float, finite_field(0.0, 100.0, description="metres")]
Prob = Annotated[float, finite_field(0.0, 1.0)]
StampNs = Annotated[int, Field(ge=0, lt=2**63, description="nanoseconds on the run's clock")]
U32 = Annotated[int, Field(ge=0, lt=2**32)]


class Strict(BaseModel):
    """Base for all wire models: unknown fields rejected, no NaN/inf anywhere."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=False)
