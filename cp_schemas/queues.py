"""A receive queue that bounds memory and shares it fairly between senders.

Zenoh hands samples to a subscriber callback faster than a process may handle them (a flood,
a burst, a slow disk). ``FairQueue`` sits between the callback and the consumer:

* it is bounded by items **and** bytes (10 MB payloads must not take a process to GBs);
* each sender (a key: ``cp/<s>/cpm/7``) has its own FIFO and the consumer takes one message
  from each sender in turn, so a flooding sender cannot delay the others' messages
  (``get_sender`` takes all of one sender's queue at once, for a consumer that keeps only
  each sender's newest);
* when full, it drops the oldest message of the sender holding the largest share of the bound
  that was exceeded: the most messages when the item bound is exceeded, the most bytes when
  the byte bound is. The flooder pays for its flood, a sender at its normal rate keeps every
  message, however much larger its messages are than the flood's (one 1 kB CPM outweighs
  sixteen 61-byte garbage messages in bytes, never in count);
* every drop is counted by cause (``too_large``, ``queue_full_items``, ``queue_full_bytes``)
  and the senders that lost most are named, for the process's health report; the drops of
  preferred senders (a server's admitted stations) are counted apart as well, by cause and by
  sender, exactly, so a health report tells a flood's losses from an admitted station's.

The callback side (``put``) does a few dict and deque operations under one lock: it runs on
Zenoh's threads and must never block them (a blocked receive thread starves the link's
keep-alives, and liveliness tokens seem to vanish).
"""

from __future__ import annotations

import heapq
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


class _Largest:
    """The sender with the largest value in ``values`` (a count or a byte total, kept by the
    owner), exact and cheap to keep: a max-heap of (value, sender) entries, each at least its
    sender's value. ``raised`` pushes an entry when a value grows; a value that shrinks keeps its
    old entry, which ``top`` corrects when it meets it at the top. Rebuilt from ``values`` when
    entries outnumber the senders twice over (memory stays proportional to the senders queued)."""

    def __init__(self, values: dict[str, int]) -> None:
        self._values = values
        self._heap: list[tuple[int, str]] = []

    def raised(self, sender: str) -> None:
        """``values[sender]`` grew."""
        if len(self._heap) > 2 * len(self._values) + 64:
            self._heap = [(-v, k) for k, v in self._values.items()]
            heapq.heapify(self._heap)
        else:
            heapq.heappush(self._heap, (-self._values[sender], sender))

    def top(self) -> str | None:
        """The sender with the largest value (None when there is none)."""
        heap = self._heap
        while heap:
            neg, sender = heap[0]
            v = self._values.get(sender)
            if v == -neg:
                return sender
            if v is None:
                heapq.heappop(heap)
            else:  # the value shrank since: the entry moves down to it
                heapq.heapreplace(heap, (-v, sender))
        return None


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
        self._counts: dict[str, int] = {}
        self._most_bytes = _Largest(self._bytes)
        self._most_items = _Largest(self._counts)
        self._items = 0
        self._total_bytes = 0
        self._cond = threading.Condition(threading.Lock())
        self.dropped: Counter[str] = Counter()
        self.dropped_from: Counter[str] = Counter()
        # of the drops, those of senders preferred at the time: by cause (since start) and by
        # sender (the senders preferred now; bounded by the caller's preferred set)
        self.dropped_preferred: Counter[str] = Counter()
        self.dropped_from_preferred: Counter[str] = Counter()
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
                self._counts[sender] = 0
                if sender in self._preferred:
                    self._ready_preferred[sender] = None
            q.append((item, nbytes))
            self._account(sender, 1, nbytes)
            kept = True
            while self._items > self.max_items or self._total_bytes > self.max_bytes:
                if self._items > self.max_items:
                    cause, victim = FULL_ITEMS, self._most_items.top()
                else:
                    cause, victim = FULL_BYTES, self._most_bytes.top()
                victim = victim if victim is not None else sender
                kept = kept and not (victim == sender and len(self._senders[sender]) == 1)
                self._drop_oldest(victim, cause)
            self._cond.notify()
            return kept

    def _account(self, sender: str, items: int, nbytes: int) -> None:
        """``items`` messages of ``nbytes`` in all added to ``sender``'s queue (negative: taken)."""
        self._items += items
        self._total_bytes += nbytes
        self._counts[sender] += items
        self._bytes[sender] += nbytes
        if items > 0:
            self._most_items.raised(sender)
            self._most_bytes.raised(sender)

    def refuse(self, sender: str, cause: str = TOO_LARGE) -> None:
        """Count a message dropped before it was even copied (e.g. over ``max_item_bytes``)."""
        with self._cond:
            self._count(cause, sender)

    def _count(self, cause: str, sender: str) -> None:
        self.dropped[cause] += 1
        if sender in self._preferred:
            self.dropped_preferred[cause] += 1
            self.dropped_from_preferred[sender] += 1
        self.dropped_from[sender] += 1
        if len(self.dropped_from) > 64:  # name the worst senders only, in bounded memory
            for k, _ in self.dropped_from.most_common()[32:]:
                del self.dropped_from[k]

    def _drop_oldest(self, sender: str, cause: str) -> None:
        _, n = self._senders[sender].popleft()
        self._account_removed(sender, n)
        self._count(cause, sender)

    def _account_removed(self, sender: str, n: int) -> None:
        self._account(sender, -1, -n)
        if not self._senders[sender]:
            self._forget(sender)

    def _forget(self, sender: str) -> None:
        """``sender`` has nothing queued any more."""
        del self._senders[sender]
        del self._bytes[sender]
        del self._counts[sender]
        self._ready_preferred.pop(sender, None)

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
            for k in [k for k in self.dropped_from_preferred if k not in preferred]:
                del self.dropped_from_preferred[k]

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
            self._total_bytes -= self._bytes[sender]
            self._forget(sender)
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

    def preferred_drops(self) -> tuple[dict[str, int], dict[str, int]]:
        """Of the drops, those of senders preferred when they were dropped: by cause (since
        start) and by sender (the senders preferred now), copies."""
        with self._cond:
            return dict(self.dropped_preferred), dict(self.dropped_from_preferred)
