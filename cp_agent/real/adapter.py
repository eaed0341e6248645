"""Python API for a real vehicle: ``RealVehicleAdapter(...).publish(ego, objects)``.

    from cp_agent.real import RealVehicleAdapter
    from cp_schemas.bus import BusConfig

    with RealVehicleAdapter(BusConfig(mode="client", connect=["tcp/127.0.0.1:7447"]),
                            station_id=42, origin="48.137,11.575") as car:
        car.publish({"lat": 48.13712, "lon": 11.57531, "heading_deg": 90.0, "speed": 8.0},
                    [{"id": 1, "lat": 48.13720, "lon": 11.57560, "class": "car"}])

It runs the same checks as ``cp-agent --source real`` (units, frames, GNSS gate, stamp order,
stall warning, age and clock-skew readout) and the same sender (rate gate, ETSI inclusion,
sequence numbers, loss/delay/jitter) and liveliness as every cp-agent.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterable
from typing import Any

from cp_schemas import models
from cp_schemas.bus import Bus, BusConfig

from ..link import LinkConfig
from ..sender import CpmSender
from .convert import local_record_from_wire
from .geo import Origin
from .intake import ClockWatch, GateConfig, Intake, StampWindow
from .record import RECORD_VERSION, EgoRecord, ObjectRecord, RealRecord


class RealVehicleAdapter:
    def __init__(
        self,
        bus_or_config: Bus | BusConfig | None,
        station_id: int,
        origin: Origin | str | None = None,
        *,
        scenario: str = "roundabout",
        rate_hz: float = 10.0,
        delay_ms: float = 0.0,
        jitter_ms: float = 0.0,
        loss: float = 0.0,
        seed: int | None = None,
        link: LinkConfig | None = None,
        etsi_rules: bool = False,
        station_type: models.StationType = models.StationType.PASSENGER_CAR,
        gate: GateConfig | None = None,
        stall_s: float = 2.0,
        max_skew_ms: float = 200.0,
        sensors: list[models.SensorInfo] | None = None,
        status_every: float = 5.0,
        window: StampWindow | None = None,
        log: logging.Logger | None = None,
    ) -> None:
        if not 0 <= int(station_id) < 2**32:
            raise ValueError("station_id must be in 0 .. 2^32-1")
        self.station_id = int(station_id)
        self.scenario = scenario
        self.log = log or logging.getLogger(f"cp-real[{station_id}]")
        if isinstance(origin, str):
            origin = Origin.parse(origin)
        self.origin = origin
        self._own_bus = not isinstance(bus_or_config, Bus)
        self.bus = bus_or_config if isinstance(bus_or_config, Bus) else Bus(bus_or_config)
        cfg = link or LinkConfig(
            rate_hz=rate_hz,
            delay_ms=delay_ms,
            jitter_ms=jitter_ms,
            loss=loss,
            seed=self.station_id if seed is None else seed,
        )
        self.sender = CpmSender(
            self.bus, scenario, self.station_id, cfg, station_type=station_type, etsi_rules=etsi_rules, log=self.log
        )
        self.intake = Intake(
            self.station_id,
            origin,
            self.log,
            gate=gate,
            sensors=sensors,
            stall_s=stall_s,
            max_skew_ms=max_skew_ms,
            clock=ClockWatch(self.bus, scenario),
            window=window,
        )
        self._lock = threading.Lock()
        self._token = self.bus.declare_alive(scenario, "agent", self.station_id)
        self._stop = threading.Event()
        self._status_every = status_every
        self._watch = threading.Thread(target=self._watchdog, name="real-watchdog", daemon=True)
        self._watch.start()
        self.log.info(
            "real vehicle %d publishing on %s (%.1f Hz), origin %s",
            self.station_id,
            self.sender.key,
            cfg.rate_hz,
            f"{origin.lat},{origin.lon}" if origin else "none (local frame only)",
        )

    # -- input -------------------------------------------------------------------------
    def publish(
        self,
        ego: EgoRecord | models.OriginatingVehicle | dict[str, Any],
        objects: Iterable[ObjectRecord | models.PerceivedObject | dict[str, Any]] = (),
        stamp: int | str | None = None,
        frame: str | None = None,
        sensors: list[models.SensorInfo] | None = None,
    ) -> bool:
        """One perception cycle. ``stamp``: UTC ns or ISO-8601 (default: now). ``frame``: 'wgs84' or
        'local' (default: wgs84 if ego has lat, else local). Returns True if accepted (it may
        still be skipped by the rate gate). Wire models (OriginatingVehicle, PerceivedObject)
        are taken as local-frame values."""
        stamp = time.time_ns() if stamp is None else stamp
        objs = list(objects)
        if isinstance(ego, models.OriginatingVehicle):
            wire_objs = [o for o in objs if isinstance(o, models.PerceivedObject)]
            if len(wire_objs) != len(objs):
                raise TypeError("with an OriginatingVehicle ego, pass PerceivedObject objects")
            rec: dict[str, Any] = local_record_from_wire(ego, wire_objs, 0)
            rec["stamp"] = stamp
        else:
            e = ego.model_dump(exclude_none=True, by_alias=True) if isinstance(ego, EgoRecord) else dict(ego)
            ol = [
                o.model_dump(exclude_none=True, by_alias=True)
                if isinstance(o, ObjectRecord)
                else (
                    local_record_from_wire(models.OriginatingVehicle(x=0, y=0), [o], 0)["objects"][0]
                    if isinstance(o, models.PerceivedObject)
                    else dict(o)
                )
                for o in objs
            ]
            fr = frame or ("wgs84" if "lat" in e else "local")
            rec = {"v": RECORD_VERSION, "stamp": stamp, "frame": fr, "ego": e, "objects": ol}
        if sensors is not None:
            rec["sensors"] = [s.model_dump() for s in sensors]
        return self.publish_record(rec)

    def publish_record(self, record: RealRecord | dict | str | bytes) -> bool:
        """One record in the documented format (dict, JSON text or RealRecord)."""
        with self._lock:
            view = self.intake.accept(record, "api")
            if view is None:
                return False
            self.sender.offer(view)
            return True

    def publish_cpm(self, cpm: models.CPM | bytes) -> bool:
        """A CPM built by the vehicle's own stack (the same path as ``--input zenoh``)."""
        payload = cpm if isinstance(cpm, (bytes, bytearray)) else cpm.model_dump_json().encode()
        with self._lock:
            view = self.intake.accept_cpm(bytes(payload), "api")
            if view is None:
                return False
            self.sender.offer(view)
            return True

    # -- readout -----------------------------------------------------------------------
    def status(self) -> str:
        s = self.sender.stats
        return (
            f"generated={s.submitted} sent={s.sent} dropped={s.dropped} in_flight={self.sender.pending()} "
            f"| {self.intake.status()}"
        )

    def _watchdog(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(0.1):
            self.intake.check_stall()
            if self._status_every > 0 and time.monotonic() - last >= self._status_every:
                last = time.monotonic()
                self.log.info("%s", self.status())

    # -- lifecycle ---------------------------------------------------------------------
    def close(self) -> None:
        self._stop.set()
        self._watch.join(timeout=1.0)
        self.sender.close(flush=True)
        try:
            self._token.undeclare()
        except Exception:
            pass
        if self._own_bus:
            self.bus.close()
        s = self.sender.stats
        self.log.info(
            "stopped: generated=%d sent=%d dropped=%d | %s", s.submitted, s.sent, s.dropped, self.intake.status()
        )

    def __enter__(self) -> RealVehicleAdapter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
