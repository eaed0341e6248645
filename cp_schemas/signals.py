"""Signal-safe stopping: SIGINT/SIGTERM set an Event from a watcher thread, never from the handler.

``cp_schemas.cli.stop_event`` arms it for a command; the bus (``Bus`` waiting for its router)
asks :func:`stop_requested` so a process blocked on a link it cannot make still stops on Ctrl-C.
"""

from __future__ import annotations

import os
import signal
import threading


class Stopper:
    """The one signal pipe and watcher thread of a process; each ``arm`` starts a fresh Event."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signals = 0
        self._fd: int | None = None
        self.armed = False

    def arm(self) -> threading.Event:
        if self._fd is None:
            r, w = os.pipe()
            os.set_blocking(w, False)
            self._fd = w
            threading.Thread(target=self._watch, args=(r,), name="signals", daemon=True).start()
        self.event, self.signals = threading.Event(), 0
        signal.set_wakeup_fd(self._fd, warn_on_full_buffer=False)
        signal.signal(signal.SIGINT, _no_op)
        signal.signal(signal.SIGTERM, _no_op)
        self.armed = True
        return self.event

    def _watch(self, fd: int) -> None:
        while data := os.read(fd, 64):
            for signum in data:  # one byte per signal: its number
                if signum not in (signal.SIGINT, signal.SIGTERM):
                    continue  # another handler's signal: not ours to act on
                self.signals += 1
                if self.signals > 1:  # a second signal while stopping: the user means it
                    os.write(2, b"second signal while stopping: exiting now\n")
                    os._exit(130)
                self.event.set()


def _no_op(_signum: int, _frame: object) -> None:
    """The Python-level handler: nothing to do (the wakeup pipe carries the signal), and it
    must not be SIG_DFL, which would kill the process, or the default SIGINT handler, which
    raises KeyboardInterrupt wherever the main thread happens to be."""


STOPPER = Stopper()
"""The process's one stopper (``cp_schemas.cli.stop_event`` arms it)."""


def stop_requested() -> bool:
    """True once the armed command got SIGINT or SIGTERM (False when nothing armed it)."""
    return STOPPER.armed and STOPPER.event.is_set()
