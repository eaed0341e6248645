"""Shared command-line plumbing: argument style, logging, clean shutdown on signals."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

DEFAULT_SCENARIO = "roundabout"


def parser(prog: str, description: str, *, bus_mode: str | None = "peer",
           scenario: bool = True) -> argparse.ArgumentParser:
    """An ArgumentParser with the flags every cp-* command shares."""
    from .bus import add_bus_arguments

    p = argparse.ArgumentParser(prog=prog, description=description,
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    if scenario:
        p.add_argument("--scenario", default=DEFAULT_SCENARIO,
                       help="scenario name: the key space cp/<scenario>/... of this run")
    if bus_mode is not None:
        add_bus_arguments(p, default_mode=bus_mode)  # type: ignore[arg-type]
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def setup_logging(level: str, name: str) -> logging.Logger:
    logging.basicConfig(level=getattr(logging, level), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", datefmt="%H:%M:%S")
    return logging.getLogger(name)


def stop_event() -> threading.Event:
    """An Event set by SIGINT or SIGTERM, so loops end cleanly and files are closed."""
    ev = threading.Event()

    def _handler(signum: int, _frame: object) -> None:
        ev.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    return ev


def fail(log: logging.Logger, message: str, code: int = 2) -> "NoReturn":  # type: ignore[name-defined]
    log.error(message)
    raise SystemExit(code)
