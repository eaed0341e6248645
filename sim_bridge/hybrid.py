"""Hybrid (vehicle-in-the-loop) mode: mirror real vehicles into the SUMO world.

Real vehicles publish CPMs (``source == SourceKind.REAL``) on ``cp/<s>/cpm/<id>`` through
``cp-agent --source real`` or ``RealVehicleAdapter``. cp-sim, run in real time with
``--hybrid``, feeds them to ``RealVehicleMirror``: each real vehicle becomes an external SUMO
vehicle (``SumoWorld.add_external`` / ``move_external``: moveToXY with free placement), so
virtual vehicles drive around it, virtual sensors see it and are occluded by it, and ground
truth lists it with ``real=True`` and the real station id.

    mirror = RealVehicleMirror(world)
    mirror.update(cpms)            # any CPMs; only real ones are kept (newest per station)
    mirror.apply(sim_time_ns)      # before world.step(): add / move / remove mirrors

The pose is taken from the CPM's originating vehicle (a real vehicle's own estimate) and
moved on by its velocity to the simulation time the next step reaches (at most
``max_extrapolate_s``), so the mirror does not lag by the link's latency. A real vehicle
whose CPMs stop for ``timeout_s`` (wall clock) is removed; it comes back with its next CPM.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass

from cp_schemas import keys, models

log = logging.getLogger("cp-sim.hybrid")


@dataclass
class _Real:
    cpm: models.CPM
    recv_mono: float
    applied_ns: int = -1


class RealVehicleMirror:
    PREFIX = "real_"

    def __init__(
        self, world, *, timeout_s: float = 2.0, max_extrapolate_s: float = 0.5, logger: logging.Logger | None = None
    ) -> None:
        self.world = world
        self.timeout_s = float(timeout_s)
        self.max_extrapolate_s = float(max_extrapolate_s)
        self.log = logger or log
        self._latest: dict[int, _Real] = {}
        self.mirrored: set[int] = set()
        self.added = self.moved = self.removed = self.ignored = 0
        self._vid: dict[int, str] = {}
        self._incarnation: dict[int, int] = {}

    def vehicle_id(self, station_id: int) -> str:
        """SUMO id of a station's mirror: ``real_<id>``; after a removal ``real_<id>_<n>`` (SUMO
        keeps the first mirror's route id, so the id cannot be reused)."""
        sid = int(station_id)
        if sid not in self._vid:
            n = self._incarnation.get(sid, 0)
            self._vid[sid] = f"{self.PREFIX}{sid}" + (f"_{n}" if n else "")
        return self._vid[sid]

    def update(self, cpms: Iterable[models.CPM], now_mono: float | None = None) -> int:
        """Take the newest real CPM per station; returns how many were new."""
        now = time.monotonic() if now_mono is None else now_mono
        n = 0
        for c in cpms:
            if not isinstance(c, models.CPM) or c.source != models.SourceKind.REAL:
                self.ignored += 1
                continue
            sid = c.header.station_id
            cur = self._latest.get(sid)
            if cur is None or c.header.generation_time_ns > cur.cpm.header.generation_time_ns:
                self._latest[sid] = _Real(c, now)
                n += 1
        return n

    def _pose(self, c: models.CPM, sim_time_ns: int | None) -> tuple[float, float, float, float]:
        e = c.originating_vehicle
        dt = 0.0
        if sim_time_ns is not None:
            dt = min(max((sim_time_ns - c.header.generation_time_ns) / 1e9, 0.0), self.max_extrapolate_s)
        yaw = e.yaw + e.yaw_rate * dt
        return e.x + e.vx * dt, e.y + e.vy * dt, math.atan2(math.sin(yaw), math.cos(yaw)), math.hypot(e.vx, e.vy)

    def apply(self, sim_time_ns: int | None = None, now_mono: float | None = None) -> None:
        """Add, move or remove mirrors; call before ``world.step()`` (moves act at the next step)."""
        now = time.monotonic() if now_mono is None else now_mono
        w = self.world
        for sid, r in list(self._latest.items()):
            vid = self.vehicle_id(sid)
            present = vid in w._external
            if now - r.recv_mono > self.timeout_s:
                if present:
                    self._remove(vid)
                    self._vid.pop(sid, None)
                    self._incarnation[sid] = self._incarnation.get(sid, 0) + 1
                    self.removed += 1
                    self.log.info("real vehicle %d: no CPM for %.1f s, mirror %s removed", sid, now - r.recv_mono, vid)
                self.mirrored.discard(sid)
                del self._latest[sid]
                continue
            x, y, yaw, speed = self._pose(r.cpm, sim_time_ns)
            e = r.cpm.originating_vehicle
            if not present:
                clash = [v for v, s in w.stations.items() if s == sid and v != vid]
                if clash:
                    self.log.warning(
                        "real vehicle %d: station id also used by virtual vehicle %s; "
                        "give the real vehicle another --station-id",
                        sid,
                        clash[0],
                    )
                w.add_external(vid, x, y, yaw, length=e.length, width=e.width, speed=speed, connected=False)
                w.set_station(vid, sid)  # ground truth carries the real station id
                self.mirrored.add(sid)
                self.added += 1
                self.log.info("real vehicle %d mirrored as %s at (%.1f, %.1f)", sid, vid, x, y)
            else:
                w.move_external(vid, x, y, yaw, speed)
                self.moved += 1
            r.applied_ns = r.cpm.header.generation_time_ns

    def _remove(self, vid: str) -> None:
        """Remove a mirror (SumoWorld.remove_vehicle drops its subscription and tables too)."""
        self.world.remove_vehicle(vid)

    def status(self) -> str:
        return f"real={sorted(self.mirrored)} added={self.added} moved={self.moved} removed={self.removed}"


class HybridMode:
    """What cp-sim needs for ``--hybrid``: subscribe to CPMs, mirror real vehicles, and run the
    simulation clock on UTC (stamps = wall time at start + simulated time), the clock real
    vehicles stamp with."""

    def __init__(
        self, bus, scenario: str, world, *, timeout_s: float = 2.0, logger: logging.Logger | None = None
    ) -> None:
        self.world = world
        self.inbox = bus.subscribe(keys.all_of(scenario, "cpm"), maxsize=20000)
        self.mirror = RealVehicleMirror(world, timeout_s=timeout_s, logger=logger)
        # sim time t <-> UTC offset + t, taken now (not rounded to a step: that alone would
        # put the sim clock up to a step behind the vehicles' stamps)
        self.time_offset_ns = time.time_ns() - world.time_ns

    def before_step(self) -> None:
        msgs = [r.msg for r in self.inbox.drain() if r.ok]
        self.mirror.update(msgs)
        self.mirror.apply(self.time_offset_ns + self.world.time_ns + self.world.step_ns)

    def status(self) -> str:
        return self.mirror.status()
