"""Pluggable view sources for cp-agent.

A source yields ``AgentView``s (the agent's ego state, sensors and perceived objects at
one instant). cp-agent turns them into CPMs with its own rate, delay, jitter and loss, so
a simulated vehicle, a replayed trace and a real vehicle all go through the same sender.

To add a source: write a class with the ``Source`` interface, a loader function that imports
it, and one line in ``REGISTRY`` (name -> loader). ``cp-agent --source NAME [ARGS...]`` then
works, and the class's ``add_arguments`` contributes its own flags to ``cp-agent --help``.
Each loader imports its module only when that source is asked for (a plain import, so the
layering test sees it), and a source whose parts are missing does not break the others.
"""

from __future__ import annotations

import argparse
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from cp_schemas import models
from cp_schemas.bus import Bus
from cp_schemas.errors import ConfigurationError, CpError, Unavailable

__all__ = ["REGISTRY", "Source", "SourceContext", "add_all_arguments", "load"]


def _replay_file() -> type:
    from .replay_file import ReplayFileSource

    return ReplayFileSource


def _sim() -> type:
    from .sim import SimSource

    return SimSource


def _real() -> type:
    from .real import RealSource

    return RealSource


REGISTRY: dict[str, Callable[[], type]] = {
    "replay-file": _replay_file,
    "sim": _sim,
    "real": _real,
}


@dataclass
class SourceContext:
    bus: Bus
    scenario: str
    station_id: int
    stop: threading.Event
    log: logging.Logger


class Source(Protocol):
    """What cp-agent needs from a source."""

    name: str

    def start(self, ctx: SourceContext) -> None:
        """Begin producing views (open files, subscribe, bind sockets)."""

    def next_view(self, timeout: float) -> models.AgentView | None:
        """The newest view not yet returned, waiting up to ``timeout`` s; None if none."""

    @property
    def finished(self) -> bool:
        """True when the source has no more views (end of a file); live sources: False."""

    def status(self) -> str:
        """One short line for the periodic status log."""

    def close(self) -> None: ...


def load(name: str) -> type:
    if name not in REGISTRY:
        raise ConfigurationError(f"unknown source {name!r}; choose one of: {', '.join(sorted(REGISTRY))}")
    try:
        return REGISTRY[name]()
    except ModuleNotFoundError as err:
        raise Unavailable(f"source {name!r} is not available in this build ({err})") from None


def add_all_arguments(parser: argparse.ArgumentParser) -> None:
    for name in REGISTRY:
        try:
            cls = load(name)
        except CpError:
            continue
        adder = getattr(cls, "add_arguments", None)
        if adder is not None:
            adder(parser.add_argument_group(f"--source {name}"))
