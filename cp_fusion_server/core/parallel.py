"""Threads for the core's per-agent work.

numpy and OpenCV release the GIL inside their kernels (gathers, compares, masked adds), so
the per-agent work of a fusion step runs on several cores from threads of one process: the
FoV (one contiguous chunk of agents per thread, geometry and windows), the label counts (one
band of rows per thread) and the reliability checks' per-agent entries. OpenCV's own pool is
best off (``cv2.setNumThreads(1)``) when these threads run: nested pools oversubscribe.
Results do not depend on the number of threads: every task writes only its own output, and
outputs are gathered in input order.

The threads live only during a call (joined before it returns): a process that forks workers
afterwards (cp-eval) has no idle pool threads whose locks a child could inherit. Starting two
threads costs ~0.1 ms, nothing next to a fusion step.

``CP_FUSION_THREADS`` (environment, read at each call) or ``set_threads(n)`` sets how many.
The default is ``1`` (everything inline): on the 2-core reference machine, idle, two threads
made every ``cp-bench fusion`` case slower (6 agents on 500²: 5.3 → 10.0 ms; 100 agents on
1000²: 90.8 → 124.3 ms; docs/benchmarks.md), the hand-offs and the GIL between the kernels
costing more than the second core gives. ``cp-bench fusion --threads N`` measures it on
another machine before setting it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")

_override: int | None = None


def threads() -> int:
    if _override is not None:
        return _override
    env = os.environ.get("CP_FUSION_THREADS", "").strip()
    if env:
        n = int(env)
        if n < 1:
            raise ValueError(f"CP_FUSION_THREADS must be >= 1, got {env!r}")
        return n
    return 1


def set_threads(n: int | None) -> None:
    """Use ``n`` threads from now on (``None``: back to the environment / CPU count)."""
    global _override
    if n is not None and n < 1:
        raise ValueError("threads must be >= 1")
    _override = n


def map_ordered(fn: Callable[[T], R], items: Sequence[T], min_items: int = 4) -> list[R]:
    """``[fn(x) for x in items]``, split over the threads when there are at least ``min_items``."""
    n = min(threads(), len(items))
    if n <= 1 or len(items) < min_items:
        return [fn(x) for x in items]
    size = -(-len(items) // n)  # contiguous chunks, one per thread: few hand-offs
    chunks = [items[i : i + size] for i in range(0, len(items), size)]
    with ThreadPoolExecutor(max_workers=len(chunks), thread_name_prefix="cp-fusion") as pool:
        parts = list(pool.map(lambda chunk: [fn(x) for x in chunk], chunks))
    return [r for part in parts for r in part]
