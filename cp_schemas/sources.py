"""One source per station key: a station heard from two bus sessions is fused as neither.

A second publisher on an honest station's key (a replay of its CPMs, stamped after the honest
ones) passes every check of a CPM on its own. What gives it away is that the key now speaks
from two Zenoh sessions: ``Received.source``, the ZenohId the sender's source info names. That
name is claimed, not proven (Zenoh passes no authenticated identity to the application; a
signature is the proof, see ``cp_schemas.signing``), so it serves as a de-duplication key: while
two sessions publish on one station's key (each heard within ``QUIET_S``), neither is fused as
that station and every CPM refused for it is counted (``InputHealth.duplicate_source``); once
one has been silent for ``QUIET_S`` the other is the station again. The honest station is held
out, not blamed: no CPM of either reaches screening meanwhile, so neither's record is touched.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Hashable

QUIET_S = 1.0
"""A source not heard for this long no longer counts as publishing on the key."""
MAX_SOURCES = 8
"""Sources remembered per station (a sender inventing sessions cannot grow the table)."""


class SourceTracker:
    """The sessions each station (or key: any hashable name) was heard from within ``QUIET_S``."""

    def __init__(self, quiet_s: float = QUIET_S) -> None:
        self.quiet_s = quiet_s
        self._heard: dict[Hashable, OrderedDict[str, float]] = {}

    def heard(self, sid: Hashable, source: str, now: float | None = None) -> bool:
        """Note a CPM of station ``sid`` from ``source``; True while another source of the
        same station was heard within ``quiet_s`` (a duplicate source)."""
        now = time.monotonic() if now is None else now
        srcs = self._heard.setdefault(sid, OrderedDict())
        srcs[source] = now
        srcs.move_to_end(source)
        for s in [s for s, t in srcs.items() if now - t > self.quiet_s]:
            del srcs[s]
        while len(srcs) > MAX_SOURCES:
            srcs.popitem(last=False)
        return len(srcs) > 1

    def conflicted(self, now: float | None = None) -> list[int]:
        """Stations (int names) heard from more than one source within ``quiet_s`` (sorted)."""
        now = time.monotonic() if now is None else now
        return sorted(
            sid
            for sid, srcs in self._heard.items()
            if isinstance(sid, int) and sum(1 for t in srcs.values() if now - t <= self.quiet_s) > 1
        )

    def forget(self, sid: Hashable) -> None:
        self._heard.pop(sid, None)
