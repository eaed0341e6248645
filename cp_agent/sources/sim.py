"""Views from the simulator: cp-sim publishes one AgentView per connected vehicle per
step on ``cp/<s>/view/<station_id>``; this source keeps only the newest (latest wins)."""

from __future__ import annotations

import argparse

from cp_schemas import keys, models
from cp_schemas.errors import ConfigurationError

from . import SourceContext


class SimSource:
    name = "sim"

    def __init__(self, source_args: list[str], args: argparse.Namespace) -> None:
        if source_args:
            raise ConfigurationError("--source sim takes no argument")
        self.views = 0
        self.rejected = 0
        self._last_ns = -1

    def start(self, ctx: SourceContext) -> None:
        self._ctx = ctx
        self._inbox = ctx.bus.subscribe(keys.view(ctx.scenario, ctx.station_id), maxsize=1000)

    def next_view(self, timeout: float) -> models.AgentView | None:
        r = self._inbox.get(timeout=timeout)
        newest: models.AgentView | None = None
        while r is not None:
            if r.msg is None:
                self.rejected += 1
                self._ctx.log.warning("bad view rejected: %s", r.rejected)
            elif isinstance(r.msg, models.AgentView) and r.msg.time_ns > self._last_ns:
                newest = r.msg
            r = self._inbox.get(timeout=0)
        if newest is not None:
            self.views += 1
            self._last_ns = newest.time_ns
        return newest

    @property
    def finished(self) -> bool:
        return False

    def status(self) -> str:
        return f"views={self.views} rejected={self.rejected}"

    def close(self) -> None:
        self._inbox.close()
