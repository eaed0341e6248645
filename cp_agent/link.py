"""The sender-side link model: rate is the caller's job; this applies loss, delay, jitter.

A message is generated (stamped, sequenced) first, then either dropped with probability
``loss`` or scheduled for sending at ``now + delay``, ``delay ~ N(delay_ms, jitter_ms)``
clipped at zero. The generation stamp is never touched, so receivers measure the added
age; sequence numbers of dropped messages are skipped, so receivers count the loss.
With jitter, messages may overtake each other, as on a real radio link; receivers
detect that by sequence number.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class LinkConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    rate_hz: float = Field(10.0, gt=0.0, le=1000.0, description="CPM generation rate")
    delay_ms: float = Field(0.0, ge=0.0, le=60000.0, description="mean added one-way delay")
    jitter_ms: float = Field(0.0, ge=0.0, le=60000.0, description="std-dev of the added delay")
    loss: float = Field(0.0, ge=0.0, le=1.0, description="probability a generated CPM is never sent")
    seed: int = 0


@dataclass
class LinkStats:
    submitted: int = 0
    dropped: int = 0
    sent: int = 0
    send_errors: int = 0


class LinkShaper:
    """Drops and delays payloads, then hands them to ``send`` from its own thread."""

    def __init__(self, cfg: LinkConfig, send: Callable[[bytes], None]) -> None:
        self.cfg = cfg
        self._send = send
        self._rng = np.random.default_rng(cfg.seed)
        self._heap: list[tuple[float, int, bytes]] = []
        self._order = itertools.count()
        self._cv = threading.Condition()
        self._closed = False
        self.stats = LinkStats()
        self._thread = threading.Thread(target=self._run, name="link-shaper", daemon=True)
        self._thread.start()

    def draw_delay_s(self) -> float:
        d = self.cfg.delay_ms
        if self.cfg.jitter_ms > 0:
            d = self._rng.normal(d, self.cfg.jitter_ms)
        return max(0.0, d) / 1000.0

    def submit(self, payload: bytes) -> bool:
        """Returns False if the message was dropped by the loss model."""
        self.stats.submitted += 1
        if self.cfg.loss > 0 and self._rng.random() < self.cfg.loss:
            self.stats.dropped += 1
            return False
        due = time.monotonic() + self.draw_delay_s()
        with self._cv:
            heapq.heappush(self._heap, (due, next(self._order), payload))
            self._cv.notify()
        return True

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._closed and (not self._heap or self._heap[0][0] > time.monotonic()):
                    wait = None if not self._heap else max(0.0, self._heap[0][0] - time.monotonic())
                    self._cv.wait(timeout=wait)
                if self._closed and not self._heap:
                    return
                # due now, or closing: messages still in flight are sent rather than lost
                _, _, payload = heapq.heappop(self._heap)
            try:
                self._send(payload)
                self.stats.sent += 1
            except Exception:
                self.stats.send_errors += 1

    def pending(self) -> int:
        with self._cv:
            return len(self._heap)

    def close(self, flush: bool = True) -> None:
        with self._cv:
            if not flush:
                self._heap.clear()
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout=5.0)
