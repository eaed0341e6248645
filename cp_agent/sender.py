"""The CPM sender shared by cp-agent's loop and the real-vehicle Python API: rate gate on the
view's clock, optional ETSI inclusion rules, CPM generation, sequence numbers and the link
model (loss, delay, jitter). One code path, so every source gets identical CPMs."""

from __future__ import annotations

import logging
from typing import Any

from cp_schemas import keys, models
from cp_schemas.bus import Bus
from cp_schemas.codec import encode

from .generation import EtsiInclusion, cpm_from_view
from .link import LinkConfig, LinkShaper


class CpmSender:
    def __init__(
        self,
        bus: Bus,
        scenario: str,
        station_id: int,
        link_cfg: LinkConfig,
        *,
        station_type: models.StationType = models.StationType.PASSENGER_CAR,
        etsi_rules: bool = False,
        log: logging.Logger | None = None,
        zone_m: float = 0.0,
    ) -> None:
        """``zone_m`` > 0: publish on the zone-routed key of the agent's position (region
        sharding: a region's server subscribes only to the zones near its tile)."""
        self.key = keys.cpm(scenario, station_id)
        self.scenario, self.station_id, self.zone_m = scenario, station_id, zone_m
        self.link_cfg = link_cfg
        self.station_type = models.StationType(station_type)
        self.log = log or logging.getLogger("cp-agent")
        self._bus = bus
        # through Bus.publish: each CPM names this session in its source info (which tells a
        # second publisher on the key apart) and carries the bus's signature if it signs
        if zone_m > 0:

            def send_routed(item: Any) -> None:  # (key, payload): the key of the zone at generation
                bus.publish(item[0], item[1], large=False)

            self.link = LinkShaper(link_cfg, send_routed)
        else:
            self.link = LinkShaper(link_cfg, self._send)
        self.period_ns = int(1e9 / link_cfg.rate_hz)
        self.inclusion = EtsiInclusion() if etsi_rules else None
        self.seq = 0
        self._next_gen_ns: int | None = None
        self.gated = 0
        self.submitted_bytes = 0  # encoded CPMs handed to the link (before its loss model)

    def _send(self, payload: bytes) -> None:
        self._bus.publish(self.key, payload, large=False)

    def offer(self, view: models.AgentView) -> models.CPM | None:
        """Generate and submit a CPM for ``view`` if the rate gate lets it through."""
        # Rate gate on the source's clock, with 1 ms tolerance for step rounding.
        nxt = self._next_gen_ns
        if nxt is not None and view.time_ns < nxt - 1_000_000:
            self.gated += 1
            return None
        self._next_gen_ns = (
            view.time_ns if nxt is None or view.time_ns - nxt > self.period_ns else nxt
        ) + self.period_ns
        objs = self.inclusion.select(view.time_ns, view.objects) if self.inclusion else None
        with_sensors = self.inclusion.sensors_due(view.time_ns) if self.inclusion else True
        try:
            cpm = cpm_from_view(
                view,
                seq=self.seq % 2**32,
                generation_time_ns=view.time_ns,
                station_type=self.station_type,
                objects=objs,
                include_sensors=with_sensors,
            )
        except ValueError as err:
            self.log.warning("view not publishable, skipped: %s", err)
            return None
        self.seq += 1
        payload = encode(cpm)
        self.submitted_bytes += len(payload)
        if self.zone_m > 0:
            ov = cpm.originating_vehicle
            zone = keys.zone_of(ov.x, ov.y, self.zone_m)
            self.link.submit((keys.cpm(self.scenario, self.station_id, zone), payload))  # type: ignore[arg-type]
        else:
            self.link.submit(payload)
        return cpm

    @property
    def stats(self):
        return self.link.stats

    def pending(self) -> int:
        return self.link.pending()

    def close(self, flush: bool = True) -> None:
        self.link.close(flush=flush)
