"""Checking real-vehicle input before it becomes a view: parse, units, frame, GNSS plausibility,
stamp window and order, feed stalls, message age and clock skew. Shared by every input path (Python API,
stdin, UDP, TCP, Zenoh), so each rejects the same things with the same counted message.

Nothing here raises on bad input: a rejected record is logged (the first few of each reason at
WARNING, the rest counted in the status line) and the caller carries on.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from cp_schemas import codec, keys, models

from .convert import record_to_view
from .geo import Origin
from .record import validate_record

LOG_FIRST = 5
"""Each rejection reason is logged this many times; after that it is only counted."""


@dataclass
class GateConfig:
    """GNSS plausibility gate: a fix must lie within ``gate_m + slack_mps * dt`` of the previous
    accepted fix moved on by its velocity·dt. ``reacquire`` consistent fixes (each plausible
    from the one before) at a new place make the gate accept the new place (the old track
    was the wrong one). After ``reset_s`` without fixes the gate starts afresh."""

    gate_m: float = 10.0
    slack_mps: float = 5.0
    reacquire: int = 5
    reset_s: float = 5.0
    enabled: bool = True


@dataclass
class StampWindow:
    """Stamps must lie in ``[now - max_age_ms, now + max_future_ms]`` of this host's UTC clock
    when they arrive. The future bound keeps one record stamped ahead (a year, an hour) from
    becoming the last accepted stamp, which would reject every real record after it as out of
    order; the age bound keeps a stuck or replayed feed from being sent as live. ``max_age_ms``
    0 turns the age bound off (feeding a recorded trace with its original stamps)."""

    max_future_ms: float = 500.0
    max_age_ms: float = 5000.0

    def check(self, stamp_ns: int, now_ns: int) -> tuple[str, str] | None:
        ahead_ms = (stamp_ns - now_ns) / 1e6
        if ahead_ms > self.max_future_ms:
            return "future_stamp", (
                f"stamp {ahead_ms:+.0f} ms ahead of this host's clock "
                f"(limit +{self.max_future_ms:g} ms): check the vehicle's time sync"
            )
        if self.max_age_ms > 0 and -ahead_ms > self.max_age_ms:
            return "too_old", f"stamp {-ahead_ms:.0f} ms old on arrival (limit {self.max_age_ms:g} ms)"
        return None


class PlausibilityGate:
    def __init__(self, cfg: GateConfig) -> None:
        self.cfg = cfg
        self._ref: tuple[int, float, float, float, float] | None = None  # t, x, y, vx, vy
        self._cand: list[tuple[int, float, float, float, float]] = []

    def _consistent(self, ref, t, x, y) -> tuple[bool, float]:
        dt = max((t - ref[0]) / 1e9, 0.0)
        px, py = ref[1] + ref[3] * dt, ref[2] + ref[4] * dt
        d = math.hypot(x - px, y - py)
        return d <= self.cfg.gate_m + self.cfg.slack_mps * dt, d

    def check(self, t: int, x: float, y: float, vx: float, vy: float) -> tuple[str, float]:
        """'ok' | 'jump' (rejected) | 'reacquired' (accepted: new track after N consistent fixes)."""
        fix = (t, x, y, vx, vy)
        if not self.cfg.enabled or self._ref is None or (t - self._ref[0]) / 1e9 > self.cfg.reset_s:
            self._ref, self._cand = fix, []
            return "ok", 0.0
        ok, d = self._consistent(self._ref, t, x, y)
        if ok:
            self._ref, self._cand = fix, []
            return "ok", d
        if self._cand and self._consistent(self._cand[-1], t, x, y)[0]:
            self._cand.append(fix)
        else:
            self._cand = [fix]
        if len(self._cand) >= self.cfg.reacquire:
            self._ref, self._cand = fix, []
            return "reacquired", d
        return "jump", d


class Window:
    """The last ``n`` values, with p50 and max."""

    def __init__(self, n: int = 200) -> None:
        self._v: deque[float] = deque(maxlen=n)
        self._lock = threading.Lock()

    def add(self, v: float) -> None:
        with self._lock:
            self._v.append(v)

    def p50_max(self) -> tuple[float, float] | None:
        with self._lock:
            if not self._v:
                return None
            a = np.fromiter(self._v, float)
        return float(np.median(a)), float(a[np.argmax(np.abs(a))])


class ClockWatch:
    """The simulation clock (``cp/<s>/clock``), extrapolated to now on this host's wall clock."""

    def __init__(self, bus, scenario: str) -> None:
        self._inbox = bus.subscribe(keys.clock(scenario), maxsize=100)
        self._last: tuple[models.Clock, int] | None = None

    def poll(self) -> None:
        while True:
            r = self._inbox.get(timeout=0)
            if r is None:
                return
            if isinstance(r.msg, models.Clock):
                self._last = (r.msg, r.recv_ns)

    def sim_now_ns(self, wall_ns: int) -> int | None:
        self.poll()
        if self._last is None:
            return None
        c, recv = self._last
        if wall_ns - recv > 5_000_000_000:  # no clock for 5 s: the simulation is gone
            return None
        rate = c.rt_factor if c.pace == "realtime" else 0.0
        return c.time_ns + int((wall_ns - recv) * rate)


class Intake:
    """Raw input -> checked ``AgentView`` (or None, counted and logged)."""

    def __init__(
        self,
        station_id: int,
        origin: Origin | None,
        log: logging.Logger,
        *,
        gate: GateConfig | None = None,
        sensors: list[models.SensorInfo] | None = None,
        stall_s: float = 2.0,
        max_skew_ms: float = 200.0,
        clock: ClockWatch | None = None,
        window: StampWindow | None = None,
    ) -> None:
        self.station_id = station_id
        self.origin = origin
        self.log = log
        self.sensors = sensors
        self.gate = PlausibilityGate(gate or GateConfig())
        self.window = window or StampWindow()
        self.stall_s = stall_s
        self.max_skew_ms = max_skew_ms
        self.clock = clock
        self.received = 0
        self.accepted = 0
        self.rejects: Counter[str] = Counter()
        self.stalls = 0
        self.reacquired = 0
        self.age_ms = Window()
        self.skew_ms = Window()
        self._skew_bad = False
        self._last_stamp: int | None = None
        self._last_input = time.monotonic()
        self._stalled = False
        self._lock = threading.Lock()

    # -- rejection bookkeeping -------------------------------------------------------------
    def reject(self, reason: str, message: str, where: str = "") -> None:
        with self._lock:
            self.rejects[reason] += 1
            n = self.rejects[reason]
        if n <= LOG_FIRST:
            more = " (further ones of this kind are only counted)" if n == LOG_FIRST else ""
            self.log.warning(
                "real input rejected [%s]%s: %s — %d so far, still running%s",
                reason,
                f" {where}" if where else "",
                message,
                n,
                more,
            )

    def _rejected(self, rej: codec.Rejected, where: str) -> None:
        msg = rej.detail or rej.reason
        self.reject(rej.reason, f"{rej.field}: {msg}" if rej.field else msg, where)

    # -- feed liveness ---------------------------------------------------------------------
    def touch(self) -> None:
        """Called on any input, good or bad."""
        now = time.monotonic()
        with self._lock:
            gap = now - self._last_input
            self._last_input = now
            was = self._stalled
            self._stalled = False
        if was:
            self.log.info("real feed resumed after %.1f s without input", gap)

    def check_stall(self) -> bool:
        """Warn once when no input came for ``stall_s``; True while stalled."""
        now = time.monotonic()
        with self._lock:
            gap = now - self._last_input
            new = gap > self.stall_s and not self._stalled
            if new:
                self._stalled = True
                self.stalls += 1
            stalled = self._stalled
        if new:
            self.log.warning(
                "real feed stalled: no input for %.1f s (limit %.1f s); still running, waiting for data",
                gap,
                self.stall_s,
            )
        return stalled

    # -- the checks ------------------------------------------------------------------------
    def accept(self, data, where: str = "", recv_ns: int | None = None) -> models.AgentView | None:
        """A record (bytes/str NDJSON line, dict or RealRecord) -> view, or None if rejected."""
        recv_ns = time.time_ns() if recv_ns is None else recv_ns
        self.touch()
        self.received += 1
        try:
            rec = validate_record(data)
            view = record_to_view(rec, self.station_id, self.origin, self.sensors)
        except codec.Rejected as rej:
            self._rejected(rej, where)
            return None
        except ValueError as err:  # map-frame bounds of the converted values
            self.reject("out_of_range", f"converted record out of the map's bounds: {str(err)[:200]}", where)
            return None
        return self._checked(view, recv_ns, where)

    def accept_cpm(self, payload: bytes, where: str = "", recv_ns: int | None = None) -> models.AgentView | None:
        """A CPM put on the bus by the vehicle's own stack -> view (same checks after decoding)."""
        recv_ns = time.time_ns() if recv_ns is None else recv_ns
        self.touch()
        self.received += 1
        try:
            cpm = codec.decode(models.CPM, payload)
        except codec.Rejected as rej:
            self._rejected(rej, where)
            return None
        if cpm.header.station_id != self.station_id:
            self.reject(
                "wrong_station",
                f"CPM from station {cpm.header.station_id} on the input of station {self.station_id}",
                where,
            )
            return None
        view = models.AgentView(
            station_id=self.station_id,
            time_ns=cpm.header.generation_time_ns,
            source=models.SourceKind.REAL,
            ego=cpm.originating_vehicle,
            sensors=cpm.sensors or (self.sensors or [models.SensorInfo()]),
            objects=cpm.objects,
        )
        return self._checked(view, recv_ns, where)

    def _checked(self, view: models.AgentView, recv_ns: int, where: str) -> models.AgentView | None:
        t = view.time_ns
        outside = self.window.check(t, recv_ns)
        if outside is not None:
            self.reject(outside[0], outside[1], where)
            return None
        if self._last_stamp is not None and t <= self._last_stamp:
            kind = "duplicate_stamp" if t == self._last_stamp else "out_of_order"
            self.reject(
                kind,
                f"stamp {t} is not after the previous record's {self._last_stamp} "
                f"({(t - self._last_stamp) / 1e6:+.1f} ms)",
                where,
            )
            return None
        e = view.ego
        verdict, d = self.gate.check(t, e.x, e.y, e.vx, e.vy)
        if verdict == "jump":
            self.reject(
                "gnss_jump",
                f"ego position jumped {d:.1f} m from where speed·dt puts it "
                f"(gate {self.gate.cfg.gate_m:g} m + {self.gate.cfg.slack_mps:g} m/s·dt); "
                f"re-accepted after {self.gate.cfg.reacquire} consistent fixes",
                where,
            )
            return None
        if verdict == "reacquired":
            self.reacquired += 1
            self.log.warning(
                "real input: GNSS re-acquired at a new position after %d consistent fixes (%.1f m from the old track)",
                self.gate.cfg.reacquire,
                d,
            )
        self._last_stamp = t
        self.accepted += 1
        self.age_ms.add((recv_ns - t) / 1e6)
        self._skew(t, recv_ns)
        return view

    def _skew(self, stamp_ns: int, recv_ns: int) -> None:
        if self.clock is None:
            return
        sim_now = self.clock.sim_now_ns(recv_ns)
        if sim_now is None:
            return
        skew = (stamp_ns - sim_now) / 1e6
        self.skew_ms.add(skew)
        bad = abs(skew) > self.max_skew_ms
        if bad and not self._skew_bad:
            self.log.warning(
                "clock skew: the vehicle's stamps are %+.0f ms off the simulation clock "
                "(limit ±%.0f ms): check the vehicle's time sync (PTP/NTP/GNSS time) or "
                "that cp-sim runs with --pace realtime --hybrid",
                skew,
                self.max_skew_ms,
            )
        elif not bad and self._skew_bad:
            self.log.info("clock skew back within ±%.0f ms (%+.0f ms)", self.max_skew_ms, skew)
        self._skew_bad = bad

    # -- readout ---------------------------------------------------------------------------
    def status(self) -> str:
        with self._lock:
            rej = dict(self.rejects)
        s = f"real in={self.received} ok={self.accepted} rejected={sum(rej.values())}"
        if rej:
            s += " {" + ", ".join(f"{k}: {v}" for k, v in sorted(rej.items())) + "}"
        s += f" stalls={self.stalls}" + (" (STALLED)" if self._stalled else "")
        if self.reacquired:
            s += f" reacquired={self.reacquired}"
        a = self.age_ms.p50_max()
        s += f" age_ms p50={a[0]:.1f} max={a[1]:.1f}" if a else " age_ms n/a"
        k = self.skew_ms.p50_max()
        s += f" skew_ms p50={k[0]:+.1f} max={k[1]:+.1f}" if k else " skew_ms n/a (no sim clock)"
        return s
