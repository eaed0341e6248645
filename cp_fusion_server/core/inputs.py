"""The core's input: one agent's latest report (what a CPM or a simulated view says), map frame."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .fov import Sensor

__all__ = ["OBJECT_COLUMNS", "AgentInput"]

#: columns of ``AgentInput.objects``
OBJECT_COLUMNS = ("x", "y", "vx", "vy", "yaw", "length", "width", "existence_conf")


@dataclass
class AgentInput:
    """One agent's latest report, in the map frame (ENU m, rad CCW from +x, ns).

    ``sensors``: list of (fov_rad, range_m, mount_x, mount_y, mount_yaw) or ``Sensor``.
    ``objects``: (n, 8) float array, columns ``OBJECT_COLUMNS`` =
    [x, y, vx, vy, yaw, length, width, existence_conf], map frame, centre of the box.
    """

    station_id: int
    t_ns: int
    x: float
    y: float
    yaw: float
    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0
    pos_std: float = 0.3
    yaw_std: float = 0.02
    length: float = 4.5
    width: float = 1.8
    sensors: Sequence[Sensor | tuple[float, ...]] = field(default_factory=lambda: [(2 * math.pi, 50.0, 0.0, 0.0, 0.0)])
    objects: np.ndarray = field(default_factory=lambda: np.zeros((0, 8)))

    def sensor_list(self) -> list[Sensor]:
        return [s if isinstance(s, Sensor) else Sensor(*map(float, s)) for s in self.sensors]
