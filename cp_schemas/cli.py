"""Shared command-line plumbing: argument style, logging, clean shutdown on signals."""

from __future__ import annotations

import argparse
import functools
import logging
import os
import re
import sys
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NoReturn

from . import signals
from .errors import ConfigurationError, CpError, Interrupted

if TYPE_CHECKING:  # the bus (and zenoh) is imported only when a command asks for its flags
    from .bus import Mode

DEFAULT_SCENARIO = "roundabout"


class ArgumentParser(argparse.ArgumentParser):
    """argparse, but a value that starts like a negative number is a value, not an unknown
    option: ``--tile -100,-100,0,100``, ``--center -50,20``, ``--origin -33.9,18.4`` work as
    written (plain argparse takes only ``-5`` or ``-5.5`` for a number and stops at the comma:
    "expected one argument"). None of our commands has an option that looks like a number."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")


def parser(
    prog: str, description: str, *, bus_mode: Mode | None = "peer", scenario: bool = True
) -> argparse.ArgumentParser:
    """An ArgumentParser with the flags every cp-* command shares: ``--scenario``, the bus
    section (``--bus.*``, ``--connect``, ``--listen``, ``--mode``), ``--config FILE`` and ``--set``."""
    from .bus import add_bus_arguments

    p = ArgumentParser(prog=prog, description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    if scenario:
        p.add_argument(
            "--scenario", default=DEFAULT_SCENARIO, help="scenario name: the key space cp/<scenario>/... of this run"
        )
    if bus_mode is not None:
        add_bus_arguments(p, default_mode=bus_mode)
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def setup_logging(level: str, name: str) -> logging.Logger:
    logging.basicConfig(
        level=getattr(logging, level),
        stream=sys.stderr,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        datefmt="%H:%M:%S",
    )
    return logging.getLogger(name)


def stop_event() -> threading.Event:
    """An Event set by SIGINT or SIGTERM, so loops end cleanly and files are closed; a second
    signal while stopping (a double Ctrl-C, or SIGINT then SIGTERM) ends the process at once
    with exit status 130.

    Signal-safe: the handler takes no lock (``Event.set`` does, and a signal arriving while the
    main thread is inside ``set`` or ``wait`` would deadlock on it). The interpreter's C-level
    handler writes the signal number to a pipe (``signal.set_wakeup_fd``), even while the main
    thread is blocked in Zenoh or another C call; a watcher thread reads it and sets the Event."""
    return signals.STOPPER.arm()


def fail(log: logging.Logger, message: str) -> NoReturn:
    """Stop a command on a bad flag: raises :class:`ConfigurationError`, which the command's
    :func:`entry_point` prints as one line and turns into exit status 2."""
    del log  # the message is printed once, by entry_point
    raise ConfigurationError(message)


def entry_point(prog: str) -> Callable[[Callable[..., int]], Callable[..., int]]:
    """Decorate a command's ``main``: the one place where errors become exit codes.

    - :class:`~cp_schemas.errors.CpError` → ``prog: message`` on stderr, its ``exit_code``;
    - a closed pipe (``cp-log info run.mcap | head``) → quiet exit 141, like any Unix tool
      killed by SIGPIPE, with no traceback and no "Exception ignored" at interpreter exit;
    - Ctrl-C before the command installed its own handler → exit 130.
    """

    def wrap(main: Callable[..., int]) -> Callable[..., int]:
        @functools.wraps(main)
        def run(argv: list[str] | None = None) -> int:
            try:
                code = main(argv)
                sys.stdout.flush()
                return code
            except CpError as err:
                print(f"{prog}: {err}", file=sys.stderr)
                if isinstance(err, Interrupted) and err.abandoned_thread:
                    _exit_now(err.exit_code)
                return err.exit_code
            except BrokenPipeError:
                _drop_stdout()
                return 141
            except KeyboardInterrupt:
                return 130

        return run

    return wrap


def _exit_now(code: int) -> NoReturn:
    """End the process without interpreter finalization (see ``Interrupted.abandoned_thread``),
    after flushing what the command has written and logged."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def _drop_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
