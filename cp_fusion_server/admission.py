"""Admission before state: what a CPM must pass before the fusion server keeps anything of it.

A CPM is a claim by a station that may be faulty or hostile. Before the server stores one
(as the station's latest, in its sequence history, in a particle filter), three checks run,
each failing with a counted reason:

* the stamp lies in the window ``[now - max_age, now + max_future]`` of the server's run
  clock. A CPM older than ``max_age`` would be left out of every step anyway (``too_old``,
  not stored); one from the future would otherwise become the station's latest and turn
  every real CPM after it into ``out_of_order`` (the station is pinned: ``future_stamp``);
* the station is admitted: it holds a live liveliness token (``cp/<s>/alive/agent/<id>``),
  or is on the explicit allow-list, or admission is open (``--admission.admit any``: replays);
* the station fits: at most ``max_stations`` stations have state at once (never more than
  a ``RegionHeader`` can list), and a station silent for ``evict_after_s`` loses its state.
  A held station whose CPMs still arrive, only too old (a flood or a slow link delays them),
  is not silent (``heard``): the delay must not make the server forget it.

Labels follow the codec's ``reason:field`` style, so they sit beside the validation
rejections in ``InputHealth.rejected``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from cp_schemas import models

STAMP_FIELD = "header.generation_time_ns"
STATION_FIELD = "header.station_id"
FUTURE = f"future_stamp:{STAMP_FIELD}"
TOO_OLD = f"too_old:{STAMP_FIELD}"
NO_TOKEN = f"no_liveliness:{STATION_FIELD}"
NOT_ALLOWED = f"not_allowed:{STATION_FIELD}"
CAPPED = f"station_cap:{STATION_FIELD}"


def policy_for(cfg: Any) -> AdmissionPolicy:
    """The policy of a ServerConfig's ``admission`` section. ``run.follow`` redoes recorded
    steps: no clock window and no liveliness (a replay has none). Raises ValueError on a bad
    ``admission.admit``."""
    a, follow = cfg.admission, cfg.run.follow
    mode, allow = parse_admit(a.admit)
    return AdmissionPolicy(
        max_age_ns=int(a.max_age_ms * 1e6),
        max_future_ns=int(a.max_future_ms * 1e6),
        mode="any" if follow else mode,
        allow=allow,
        max_stations=a.max_stations,
        evict_after_s=a.evict_after_s,
        check_stamps=follow is None,
    )


def merged_drops(inboxes: list[Any]) -> dict[str, int]:
    """Receive-queue drops by cause over several inboxes (None entries skipped)."""
    drops: dict[str, int] = {}
    for inbox in inboxes:
        for cause, n in (inbox.drops() if inbox is not None else {}).items():
            drops[cause] = drops.get(cause, 0) + n
    return drops


def parse_admit(spec: str) -> tuple[str, frozenset[int]]:
    """``alive`` | ``any`` | ``ids:1,2,3`` -> (mode, allow-list). Raises ValueError."""
    s = spec.strip().lower()
    if s in ("alive", "any"):
        return s, frozenset()
    kind, _, rest = s.partition(":")
    if kind == "ids" and rest:
        try:
            ids = frozenset(int(v) for v in rest.split(",") if v.strip())
        except ValueError:
            raise ValueError(f"admission.admit {spec!r}: ids must be integers, e.g. ids:1,2,3") from None
        if ids and all(0 <= i < 2**32 for i in ids):
            return "ids", ids
    raise ValueError(f"admission.admit {spec!r}: use alive | any | ids:1,2,3")


@dataclass
class AdmissionPolicy:
    """The knobs (from ``ServerConfig``)."""

    max_age_ns: int
    max_future_ns: int
    mode: str = "alive"  # alive | any | ids
    allow: frozenset[int] = frozenset()
    max_stations: int = 256
    evict_after_s: float = 10.0
    check_stamps: bool = True


@dataclass
class Admission:
    """Decides, per CPM, whether the server may keep it; remembers when each admitted
    station was last heard so silent ones can be evicted."""

    policy: AdmissionPolicy
    last_heard: dict[int, float] = field(default_factory=dict)  # station -> monotonic s

    def __post_init__(self) -> None:
        if not 1 <= self.policy.max_stations <= models.MAX_AGENTS:
            raise ValueError(f"max_stations must be in 1..{models.MAX_AGENTS}")

    def stamp(self, generation_ns: int, now_ns: int) -> str | None:
        """A rejection label (future or too old), or None when the stamp is in the window."""
        if not self.policy.check_stamps:
            return None
        if generation_ns > now_ns + self.policy.max_future_ns:
            return FUTURE
        if generation_ns < now_ns - self.policy.max_age_ns:
            return TOO_OLD
        return None

    def station(self, sid: int, alive: set[int]) -> str | None:
        """A rejection label, or None when ``sid`` may have state (and it is marked heard)."""
        p = self.policy
        if p.mode == "alive" and sid not in alive:
            return NO_TOKEN
        if p.mode == "ids" and sid not in p.allow:
            return NOT_ALLOWED
        if sid not in self.last_heard and len(self.last_heard) >= p.max_stations:
            return CAPPED
        self.last_heard[sid] = time.monotonic()
        return None

    def heard(self, sid: int) -> None:
        """A CPM of admitted station ``sid`` arrived that was refused as too old: it is not silent."""
        if sid in self.last_heard:
            self.last_heard[sid] = time.monotonic()

    def forget(self, sid: int) -> None:
        self.last_heard.pop(sid, None)

    def silent(self, now: float | None = None) -> list[int]:
        """Stations not heard for ``evict_after_s`` (the caller drops their state)."""
        now = time.monotonic() if now is None else now
        cut = now - self.policy.evict_after_s
        return [sid for sid, t in self.last_heard.items() if t < cut]
