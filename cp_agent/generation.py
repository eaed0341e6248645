"""CPM generation: building a CPM from a view, and ETSI-style object inclusion rules.

ETSI TS 103 324 includes an object when it is new, has moved more than 4 m, changed
speed by more than 0.5 m/s or heading by more than 4 degrees since it was last sent, or
was last sent 1 s or more ago; the sensor information container at least every 1 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from cp_schemas import models


@dataclass
class _Sent:
    t_ns: int
    x: float
    y: float
    speed: float
    yaw: float


@dataclass
class EtsiInclusion:
    """Which objects of a view go into this CPM (state kept per object id)."""

    position_m: float = 4.0
    speed_mps: float = 0.5
    heading_rad: float = math.radians(4.0)
    max_gap_ns: int = 1_000_000_000
    sensor_gap_ns: int = 1_000_000_000
    _last: dict[int, _Sent] = field(default_factory=dict)
    _last_sensors_ns: int | None = None

    def select(self, t_ns: int, objects: list[models.PerceivedObject]) -> list[models.PerceivedObject]:
        chosen = []
        for o in objects:
            speed = math.hypot(o.vx, o.vy)
            prev = self._last.get(o.object_id)
            dyaw = abs((o.yaw - prev.yaw + math.pi) % (2 * math.pi) - math.pi) if prev else 0.0
            if (
                prev is None
                or t_ns - prev.t_ns >= self.max_gap_ns
                or math.hypot(o.x - prev.x, o.y - prev.y) > self.position_m
                or abs(speed - prev.speed) > self.speed_mps
                or dyaw > self.heading_rad
            ):
                chosen.append(o)
                self._last[o.object_id] = _Sent(t_ns, o.x, o.y, speed, o.yaw)
        # forget objects not seen for a while, so the table stays bounded
        stale = [k for k, v in self._last.items() if t_ns - v.t_ns > 10 * self.max_gap_ns]
        for k in stale:
            del self._last[k]
        return chosen

    def defer(self, objects: list[models.PerceivedObject]) -> None:
        """Objects selected but not sent (no room in the message): due again next time."""
        for o in objects:
            self._last.pop(o.object_id, None)

    def sensors_due(self, t_ns: int) -> bool:
        if self._last_sensors_ns is None or t_ns - self._last_sensors_ns >= self.sensor_gap_ns:
            self._last_sensors_ns = t_ns
            return True
        return False


def cpm_from_view(
    view: models.AgentView,
    *,
    seq: int,
    generation_time_ns: int,
    station_type: models.StationType = models.StationType.PASSENGER_CAR,
    objects: list[models.PerceivedObject] | None = None,
    include_sensors: bool = True,
) -> models.CPM:
    """A CPM carrying ``view``'s ego state, sensors and (selected) objects."""
    return models.CPM(
        header=models.Header(
            station_id=view.station_id, station_type=station_type, generation_time_ns=generation_time_ns, seq=seq
        ),
        source=view.source,
        originating_vehicle=view.ego,
        sensors=view.sensors if include_sensors else [],
        objects=view.objects if objects is None else objects,
    )
