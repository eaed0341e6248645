"""Keeping ``cp/<s>/map`` retained on the bus: a queryable answering late joiners, and a periodic
re-publication so every recording of the run holds the frame (cp-record writes it like any key)."""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

import zenoh

from . import codec, keys
from .mapframe import MapFrame

if TYPE_CHECKING:
    from .bus import Bus

log = logging.getLogger("cp.mapframe")


class MapFrameService:
    """Keeps ``cp/<s>/map`` retained: answers queries and re-publishes every ``period_s``."""

    def __init__(self, bus: Bus, frame: MapFrame, period_s: float = 1.0) -> None:
        self.bus, self.frame, self.period_s = bus, frame, period_s
        self.key = keys.map_frame(frame.scenario)
        self.payload = codec.encode(frame)
        self._stop = threading.Event()
        self._queryable = bus.session.declare_queryable(self.key, self._answer)
        self.bus.publish(self.key, self.payload)
        self._thread = threading.Thread(target=self._run, name="map-frame", daemon=True)
        self._thread.start()

    def _answer(self, query: zenoh.Query) -> None:
        try:
            query.reply(self.key, self.payload)
        except Exception as e:
            log.debug("map frame reply failed: %s", e)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.bus.publish(self.key, self.payload)
            except Exception as e:
                log.debug("map frame publish failed: %s", e)
                return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        try:
            self._queryable.undeclare()  # type: ignore[no-untyped-call]
        except Exception:
            pass


def fetch(bus: Bus, scenario: str, timeout_s: float = 2.0) -> MapFrame | None:
    """Ask the bus for the scenario's MapFrame (a query, then the periodic publication)."""
    key = keys.map_frame(scenario)
    try:
        for reply in bus.session.get(key, timeout=min(timeout_s, 1.0)):
            if reply.ok is not None:
                return codec.decode(MapFrame, reply.ok.payload.to_bytes())
    except Exception as e:
        log.debug("map frame query failed: %s", e)
    inbox = bus.subscribe(key, maxsize=4)
    try:
        r = inbox.get(timeout=timeout_s)
        if r is not None and isinstance(r.msg, MapFrame):
            return r.msg
    finally:
        inbox.close()
    return None
