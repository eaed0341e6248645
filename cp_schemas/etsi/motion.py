"""Ego velocity and yaw rate for ETSI CPMs, whose originating vehicle container has neither."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from .. import models


@dataclass
class EgoMotion:
    """Ego velocity and yaw rate from consecutive reference positions (ETSI's CPM has none)."""

    max_gap_ns: int = 1_500_000_000
    _last: dict[int, tuple[int, float, float, float]] = field(default_factory=dict)

    def update(self, station: int, t_ns: int, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        prev = self._last.get(station)
        self._last[station] = (t_ns, x, y, yaw)
        if len(self._last) > 4096:
            self._last.pop(next(iter(self._last)))
        if prev is None or not 0 < t_ns - prev[0] <= self.max_gap_ns:
            return 0.0, 0.0, 0.0
        dt = (t_ns - prev[0]) / 1e9
        dyaw = (yaw - prev[3] + math.pi) % (2 * math.pi) - math.pi
        lim = models.SPEED
        vx, vy = (x - prev[1]) / dt, (y - prev[2]) / dt
        if math.hypot(vx, vy) > lim:
            return 0.0, 0.0, 0.0
        return vx, vy, max(-models.YAW_RATE, min(models.YAW_RATE, dyaw / dt))
