"""Replay an NDJSON trace of AgentView records (one JSON object per line).

Lines are replayed with their original relative timing. By default each view is
re-stamped onto this run's clock (now + offset), so receivers see live-looking ages;
``--keep-stamps`` keeps the trace's own stamps. Bad lines are reported with their line
number and skipped: a damaged trace replays everything that can be read.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from cp_schemas import codec, models
from cp_schemas.errors import ConfigurationError, RejectedInput

from . import SourceContext


class ReplayFileSource:
    name = "replay-file"

    @staticmethod
    def add_arguments(g: argparse._ArgumentGroup) -> None:
        g.add_argument("--loop", action="store_true", help="replay-file: start again at the end")
        g.add_argument(
            "--keep-stamps",
            action="store_true",
            help="replay-file: keep the trace's time stamps instead of re-stamping to now",
        )
        g.add_argument("--speed", type=float, default=1.0, help="replay-file: playback speed factor")

    def __init__(self, source_args: list[str], args: argparse.Namespace) -> None:
        if len(source_args) != 1:
            raise ConfigurationError("--source replay-file needs one argument: the NDJSON trace path")
        self.path = Path(source_args[0])
        if not self.path.is_file():
            raise ConfigurationError(f"trace file not found: {self.path}")
        self.loop = bool(getattr(args, "loop", False))
        self.keep_stamps = bool(getattr(args, "keep_stamps", False))
        self.speed = float(getattr(args, "speed", 1.0))
        if self.speed <= 0:
            raise ConfigurationError("--speed must be > 0")
        self.bad_lines = 0
        self._views: list[models.AgentView] = []
        self._i = 0
        self._finished = False

    def start(self, ctx: SourceContext) -> None:
        self._ctx = ctx
        with self.path.open("rb") as fh:
            for lineno, line in enumerate(fh, 1):
                if not line.strip():
                    continue
                try:
                    v = codec.decode(models.AgentView, line)
                except codec.Rejected as rej:
                    self.bad_lines += 1
                    ctx.log.warning("%s:%d skipped: %s", self.path, lineno, rej)
                    continue
                self._views.append(v.model_copy(update={"station_id": ctx.station_id}))
        if not self._views:
            raise RejectedInput(f"no readable views in {self.path}")
        self._views.sort(key=lambda v: v.time_ns)
        self._t0_trace = self._views[0].time_ns
        self._t0_wall = time.time_ns()
        self._t0_mono = time.monotonic()
        ctx.log.info(
            "replaying %d views (%.1f s) from %s",
            len(self._views),
            (self._views[-1].time_ns - self._t0_trace) / 1e9,
            self.path,
        )

    def next_view(self, timeout: float) -> models.AgentView | None:
        if self._i >= len(self._views):
            if not self.loop:
                self._finished = True
                time.sleep(min(timeout, 0.05))
                return None
            span = self._views[-1].time_ns - self._t0_trace
            self._t0_mono += span / 1e9 / self.speed + 0.1
            self._t0_wall += int((span / self.speed) + 1e8)
            self._i = 0
        v = self._views[self._i]
        due = self._t0_mono + (v.time_ns - self._t0_trace) / 1e9 / self.speed
        wait = due - time.monotonic()
        if wait > timeout:
            time.sleep(timeout)
            return None
        if wait > 0:
            time.sleep(wait)
        # skip ahead to the newest view that is due (the agent wants the freshest)
        while self._i + 1 < len(self._views):
            nxt = self._views[self._i + 1]
            if self._t0_mono + (nxt.time_ns - self._t0_trace) / 1e9 / self.speed > time.monotonic():
                break
            self._i += 1
            v = nxt
        self._i += 1
        if self.keep_stamps:
            return v
        stamp = self._t0_wall + int((v.time_ns - self._t0_trace) / self.speed)
        return v.model_copy(update={"time_ns": stamp})

    @property
    def finished(self) -> bool:
        return self._finished

    def status(self) -> str:
        return f"trace {self._i}/{len(self._views)} bad_lines={self.bad_lines}"

    def close(self) -> None:
        pass
