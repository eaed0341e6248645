"""A receive queue that bounds memory and shares it fairly between senders.

Zenoh hands samples to a subscriber callback faster than a process may handle them (a flood,
a burst, a slow disk). ``FairQueue`` sits between the callback and the consumer:

* it is bounded by items **and** bytes (10 MB payloads must not take a process to GBs);
* each sender (a key: ``cp/<s>/cpm/7``) has its own FIFO and the consumer takes one message
  from each sender in turn, so a flooding sender cannot delay the others' messages
  (``get_sender`` takes all of one sender's queue at once, for a consumer that keeps only
  each sender's newest);
* when full, it drops the oldest message of the sender holding the most bytes: the flooder
  pays for its flood, a sender at its normal rate keeps every message;
* every drop is counted by cause (``too_large``, ``queue_full_items``, ``queue_full_bytes``)
  and the senders that lost most are named, for the process's health report.

The callback side (``put``) does a few dict and deque operations under one lock: it runs on
Zenoh's threads and must never block them (a blocked receive thread starves the link's
keep-alives, and liveliness tokens seem to vanish).
"""

from __future__ import annotations

import threading
import time
from collections import Counter, OrderedDict, deque
from typing import Generic, TypeVar

T = TypeVar("T")

TOO_LARGE = "too_large"
FULL_ITEMS = "queue_full_items"
FULL_BYTES = "queue_full_bytes"
#: with preferred senders waiting, every PLAIN_EVERY-th turn still goes to the sender first in line
PLAIN_EVERY = 4


class FairQueue(Generic[T]):
    """Bounded multi-sender FIFO with round-robin service and drop-from-the-largest."""

    def __init__(self, max_items: int = 10000, max_bytes: int = 256 * 2**20, max_item_bytes: int | None = None) -> None:
        if max_items < 1 or max_bytes < 1:
            raise ValueError("max_items and max_bytes must be >= 1")
        self.max_items = max_items
        self.max_bytes = max_bytes
        self.max_item_bytes = max_item_bytes if max_item_bytes is not None else max_bytes
        self._senders: OrderedDict[str, deque[tuple[T, int]]] = OrderedDict()
        self._bytes: dict[str, int] = {}
        self._largest: str | None = None
        self._items = 0
        self._total_bytes = 0
        self._cond = threading.Condition(threading.Lock())
        self.dropped: Counter[str] = Counter()
        self.dropped_from: Counter[str] = Counter()
        # preferred senders (e.g. the stations a server already holds) with items queued, served
        # before the others except every PLAIN_EVERY-th turn: thousands of keys flooding at once
        # cannot keep a known sender's next message waiting behind all of them
        self._preferred: frozenset[str] = frozenset()
        self._ready_preferred: OrderedDict[str, None] = OrderedDict()
        self._turn = 0

    # -- producer side (Zenoh threads) -------------------------------------------------
    def put(self, sender: str, item: T, nbytes: int) -> bool:
        """Enqueue; False if ``item`` itself was dropped (too large, or its sender is the
        largest one of a full queue). Never blocks."""
        with self._cond:
            if nbytes > self.max_item_bytes:
                self._count(TOO_LARGE, sender)
                return False
            q = self._senders.get(sender)
            if q is None:
                q = self._senders[sender] = deque()
                self._bytes[sender] = 0
                if sender in self._preferred:
                    self._ready_preferred[sender] = None
            q.append((item, nbytes))
            self._bytes[sender] += nbytes
            self._items += 1
            self._total_bytes += nbytes
            if self._largest is None or self._bytes[sender] > self._bytes.get(self._largest, -1):
                self._largest = sender
            kept = True
            while self._items > self.max_items or self._total_bytes > self.max_bytes:
                cause = FULL_ITEMS if self._items > self.max_items else FULL_BYTES
                victim = self._largest if self._largest in self._senders else sender
                kept = kept and not (victim == sender and len(self._senders[sender]) == 1)
                self._drop_oldest(victim, cause)
            self._cond.notify()
            return kept

    def refuse(self, sender: str, cause: str = TOO_LARGE) -> None:
        """Count a message dropped before it was even copied (e.g. over ``max_item_bytes``)."""
        with self._cond:
            self._count(cause, sender)

    def _count(self, cause: str, sender: str) -> None:
        self.dropped[cause] += 1
        self.dropped_from[sender] += 1
        if len(self.dropped_from) > 64:  # name the worst senders only, in bounded memory
            for k, _ in self.dropped_from.most_common()[32:]:
                del self.dropped_from[k]

    def _drop_oldest(self, sender: str, cause: str) -> None:
        _, n = self._senders[sender].popleft()
        self._account_removed(sender, n)
        self._count(cause, sender)

    def _account_removed(self, sender: str, n: int) -> None:
        self._items -= 1
        self._total_bytes -= n
        self._bytes[sender] -= n
        if not self._senders[sender]:
            del self._senders[sender]
            del self._bytes[sender]
            self._ready_preferred.pop(sender, None)
            if self._largest == sender:
                self._largest = max(self._bytes, key=self._bytes.__getitem__) if self._bytes else None

    # -- consumer side -------------------------------------------------------------------
    def prefer(self, senders: set[str] | frozenset[str]) -> None:
        """Serve these senders first (all but every ``PLAIN_EVERY``-th turn, so the others still
        move); replaces the previous set."""
        preferred = frozenset(senders)
        with self._cond:
            if preferred == self._preferred:
                return  # the usual call (every intake, same stations): no scan of the senders
            self._preferred = preferred
            self._ready_preferred = OrderedDict((k, None) for k in self._senders if k in preferred)

    def _next_sender(self) -> tuple[str, deque[tuple[T, int]]]:
        """The sender whose turn it is (the queue is not empty); it goes to the back."""
        self._turn += 1
        if self._ready_preferred and (self._turn % PLAIN_EVERY or len(self._ready_preferred) == len(self._senders)):
            sender = next(iter(self._ready_preferred))
            self._ready_preferred.move_to_end(sender)
        else:
            sender = next(iter(self._senders))
        self._senders.move_to_end(sender)
        return sender, self._senders[sender]

    def get(self, timeout: float | None = 0) -> T | None:
        """The next item, one sender after another; None if empty after ``timeout`` s
        (0: do not wait, None: wait forever)."""
        with self._cond:
            if not self._senders and timeout != 0:
                deadline = None if timeout is None else time.monotonic() + timeout
                while not self._senders:
                    left = None if deadline is None else deadline - time.monotonic()
                    if left is not None and left <= 0:
                        break
                    self._cond.wait(left)
            if not self._senders:
                return None
            sender, q = self._next_sender()
            item, n = q.popleft()
            self._account_removed(sender, n)
            return item

    def get_sender(self, max_items: int | None = None) -> tuple[str, list[T]] | None:
        """What one sender has queued (oldest first; at most ``max_items`` of it per turn), the
        senders taken in turn; None when empty. Never waits. For a consumer that wants each
        sender's newest message. The cap keeps one sender's backlog of thousands (a flood on
        one key) from being handed over, and worked through, in a single turn while the other
        senders wait: the rest of it stays queued and the sender goes to the back."""
        with self._cond:
            if not self._senders:
                return None
            sender, q = self._next_sender()
            if max_items is not None and len(q) > max_items:
                part = []
                for _ in range(max_items):
                    item, n = q.popleft()
                    self._account_removed(sender, n)
                    part.append(item)
                return sender, part
            items = [item for item, _ in q]
            self._items -= len(q)
            self._total_bytes -= self._bytes.pop(sender)
            del self._senders[sender]
            self._ready_preferred.pop(sender, None)
            if self._largest == sender:
                self._largest = max(self._bytes, key=self._bytes.__getitem__) if self._bytes else None
            return sender, items

    def __len__(self) -> int:
        return self._items

    @property
    def nbytes(self) -> int:
        return self._total_bytes

    @property
    def total_dropped(self) -> int:
        with self._cond:
            return sum(self.dropped.values())

    def drops(self) -> dict[str, int]:
        """Drops by cause so far (a copy)."""
        with self._cond:
            return dict(self.dropped)
