"""Worker processes for the FoV windows of a fusion step (``cp-fusion --workers N``).

The agents' fields of view are the largest part of a step (``cp-bench fusion``: 38 of 75 ms
for 100 agents on 1000²), and every agent's view depends on its own request only. Threads
cannot put that work on a second core here: it is thousands of small numpy calls, each of
which takes the GIL back, and two threads were slower than one (``core.parallel``). Processes
can: ``ViewWorkers`` is a drop-in for ``core.fov.compute_views`` that splits the agents into
``N + 1`` contiguous chunks, computes the first in this process while ``N`` worker processes
compute the others with the very same function, and returns the views in input order, bit for
bit what one process gives (tests/test_view_workers.py). The size of this process's chunk
adapts step by step so that both sides finish together; it decides only who computes a view.

A worker hands its views back without sending them through the pipe: it writes every array
into a shared-memory file (``memfd``) of its own, an *arena*, and only the layout travels.
This process maps each arena once (the file descriptor crosses the worker's Unix socket) and
the views it returns are read-only arrays in that mapping. An arena is leased while any of
those arrays lives, and a worker writes only into arenas this process has handed back, so a
caller may keep a step's views as long as it likes (the worker then opens another arena).
Nothing is left in ``/dev/shm``, and its size limit (64 MB in a container) does not apply.

A worker that fails, dies or hangs fails the step with a clear error (the server counts it
and goes on) and is started afresh for the next one. Workers stop with their owner
(``close``, or when it is garbage-collected) and on their own when this process goes away.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import mmap
import multiprocessing as mp
import os
import time
import traceback
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.reduction import recv_handle, send_handle

import numpy as np

from cp_schemas.geometry.grid import GridSpec

from .core.fov import AgentView, ViewRequest, compute_views

ARRAY_FIELDS = ("labels", "occ_rows", "occ_cols", "ego_rows", "ego_cols", "obj_cells", "obj_covered")
ALIGN = 64
REPLY_TIMEOUT_S = 60.0
"""A worker that has not answered in this long is taken for hung: killed, the step fails."""
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters

Layout = list[tuple[int, int, int, list[tuple[int, str, tuple[int, ...]]]]]


class ViewWorkerError(RuntimeError):
    """A worker failed its part of a step (its traceback, or how it was lost)."""


@dataclass(frozen=True)
class Reply:
    """A worker's views: where each one's arrays lie in arena ``arena`` (per view: station_id,
    r0, c0, and per array field (offset, dtype, shape)); ``new_arena``: its file descriptor
    follows the message; ``busy_s``: the worker's time on the chunk (computing and packing)."""

    arena: int
    nbytes: int
    views: Layout
    new_arena: bool
    busy_s: float


def layout(views: Sequence[AgentView]) -> tuple[Layout, list[tuple[int, np.ndarray]], int]:
    """Where every array of ``views`` goes in an arena: (layout, (offset, array) pairs, bytes)."""
    entries, parts, offset = [], [], 0
    for v in views:
        fields = []
        for name in ARRAY_FIELDS:
            a = np.ascontiguousarray(getattr(v, name))
            fields.append((offset, a.dtype.str, a.shape))
            parts.append((offset, a))
            offset += -(-a.nbytes // ALIGN) * ALIGN
        entries.append((int(v.station_id), int(v.r0), int(v.c0), fields))
    return entries, parts, max(offset, ALIGN)


class Arena:
    """A worker's shared-memory file, mapped once and written again whenever it is handed back
    (a fresh file every step would pay every page's first touch on both sides: 7 ms in the
    worker and 5 ms here for 12 MB on the reference machine)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.fd = os.memfd_create("cp-fusion-views", os.MFD_CLOEXEC)
        os.ftruncate(self.fd, size)
        self.mm = mmap.mmap(self.fd, size, flags=mmap.MAP_SHARED | mmap.MAP_POPULATE)

    def write(self, parts: list[tuple[int, np.ndarray]]) -> None:
        buf = np.frombuffer(self.mm, dtype=np.uint8)
        for at, a in parts:
            if a.nbytes:
                buf[at : at + a.nbytes] = a.reshape(-1).view(np.uint8)
        del buf


def read_views(reply: Reply, mm: mmap.mmap, on_release) -> list[AgentView]:
    """The views of ``reply`` as read-only arrays in the arena's mapping ``mm``; ``on_release()``
    runs once none of them is left (the arena may then be written again)."""
    lease = (ctypes.c_char * reply.nbytes).from_buffer(mm)  # every array below keeps it alive
    weakref.finalize(lease, on_release)
    buf = np.frombuffer(lease, dtype=np.uint8)  # type: ignore[call-overload]  # a ctypes array exports a buffer
    buf.flags.writeable = False
    out = []
    for sid, r0, c0, fields in reply.views:
        arrays = {}
        for name, (at, dtype, shape) in zip(ARRAY_FIELDS, fields):
            dt = np.dtype(dtype)
            n = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
            arrays[name] = buf[at : at + n].view(dt).reshape(shape)
        out.append(AgentView(station_id=sid, r0=r0, c0=c0, **arrays))
    return out


def keep_freed_memory(mmap_below: int = 64 * 2**20, trim_above: int = 512 * 2**20) -> bool:
    """Let glibc keep freed memory for the next step instead of giving it back to the OS: a
    chunk's windows (MBs) are freed once packed and allocated again at the next step, and with
    glibc's defaults a block above its mmap threshold goes back to the OS when freed, so the
    next step pays its pages' first touch again. True when set (glibc only)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        return bool(libc and libc.mallopt(M_MMAP_THRESHOLD, mmap_below) and libc.mallopt(M_TRIM_THRESHOLD, trim_above))
    except (OSError, AttributeError):
        return False


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of one process and its threads (Linux ``/proc``; NaN elsewhere
    or when it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _arena_for(arenas: dict[int, Arena], free: list[int], nbytes: int) -> tuple[int, bool]:
    """A handed-back arena that holds ``nbytes`` (the smallest), else a new one: (id, new)."""
    fits = sorted((arenas[i].size, i) for i in free if i in arenas and arenas[i].size >= nbytes)
    if fits:
        return fits[0][1], False
    k = max(arenas, default=-1) + 1
    arenas[k] = Arena(max(2**20, -(-nbytes * 5 // 4 // mmap.PAGESIZE) * mmap.PAGESIZE))
    return k, True


def _serve(conn: Connection, parent_pid: int) -> None:
    """A worker: compute the views of each chunk it is sent, until told to stop or orphaned."""
    import cv2

    from .core import parallel

    cv2.setNumThreads(1)
    parallel.set_threads(1)
    keep_freed_memory()
    static: np.ndarray | None = None
    arenas: dict[int, Arena] = {}
    while True:
        try:
            if not conn.poll(1.0):
                if os.getppid() != parent_pid:
                    return  # the owner is gone
                continue
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        if msg[0] == "static":
            static = msg[1]
            continue
        _, spec, requests, margin, bin_scale, free = msg
        t0 = time.perf_counter()
        try:
            entries, parts, nbytes = layout(compute_views(spec, requests, margin, static, bin_scale))
            k, new = _arena_for(arenas, free, nbytes)
            arenas[k].write(parts)
        except Exception:
            conn.send(("error", traceback.format_exc()))
            continue
        try:
            conn.send(("ok", Reply(k, nbytes, entries, new, time.perf_counter() - t0)))
            if new:
                send_handle(conn, arenas[k].fd, parent_pid)
        except (BrokenPipeError, OSError):
            return


@dataclass
class _Worker:
    """One worker process, its pipe, and its arenas as mapped here (free: handed back)."""

    proc: mp.process.BaseProcess
    conn: Connection
    static: object = None  # the static map it holds (by identity)
    maps: dict[int, mmap.mmap] = field(default_factory=dict)
    free: set[int] = field(default_factory=set)

    @classmethod
    def start(cls, ctx: mp.context.SpawnContext, k: int) -> _Worker:
        conn, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_serve, args=(child, os.getpid()), name=f"cp-fusion-views-{k}", daemon=True)
        proc.start()
        child.close()
        return cls(proc, conn)

    def stop(self, timeout_s: float = 2.0) -> None:
        try:
            self.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(timeout_s)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout_s)
        self.conn.close()


def _stop_all(workers: list[_Worker]) -> None:
    for w in workers:
        w.stop()
    workers.clear()


class ViewWorkers:
    """``compute_views`` over ``n`` worker processes and this one (see the module's text)."""

    def __init__(self, n: int, min_agents: int = 8) -> None:
        if n < 1:
            raise ValueError(f"ViewWorkers needs at least one worker, got {n}")
        self.n = n
        self.min_agents = min_agents
        self.share = 1.0 / (n + 1)  # of the agents computed here (adapted each call, ``_balance``)
        self.split_calls = 0
        self._ctx = mp.get_context("spawn")  # never fork a process that runs Zenoh's threads
        self._workers = [_Worker.start(self._ctx, k) for k in range(n)]
        self._finalizer = weakref.finalize(self, _stop_all, self._workers)

    def close(self) -> None:
        self._finalizer()

    def describe(self) -> str:
        """For a status line: how many calls were split, and this process's share of the agents."""
        return f" view_workers={self.n} split_steps={self.split_calls} share_here={self.share:.2f}"

    def cpu_s(self) -> float:
        """The workers' CPU time (user + system, seconds; Linux ``/proc``, else NaN)."""
        return sum(process_cpu_s(w.proc.pid) for w in self._workers if w.proc.pid is not None)

    def __call__(
        self,
        spec: GridSpec,
        requests: list[ViewRequest],
        margin: float = 0.0,
        static: np.ndarray | None = None,
        bin_scale: float = 1.0,
    ) -> list[AgentView]:
        """What ``compute_views(spec, requests, margin, static, bin_scale)`` returns."""
        if not self._workers:
            raise ViewWorkerError("view workers are closed")
        if len(requests) < self.min_agents:
            return compute_views(spec, requests, margin, static, bin_scale)
        chunks = self._split(requests)
        self.split_calls += 1
        failed: Exception | None = None
        sent = []  # (index, worker) of every chunk sent: each reply is read below, even on failure
        for k, (w, chunk) in enumerate(zip(self._workers, chunks[1:])):
            try:
                self._send(w, static, ("views", spec, chunk, margin, bin_scale, sorted(w.free)))
                sent.append((k, w))
            except ViewWorkerError as err:
                failed = failed or err
        t0 = time.perf_counter()
        try:
            mine = [] if failed else compute_views(spec, chunks[0], margin, static, bin_scale)
        except Exception as err:  # the workers' replies are still read below
            failed, mine = err, []
        t_mine = time.perf_counter() - t0
        parts, t_workers = [mine], []
        for k, w in sent:  # every reply is read, so none is left for the next step
            try:
                views, t_busy = self._receive(k, w)
                parts.append(views)
                t_workers.append(t_busy)
            except ViewWorkerError as err:
                failed = failed or err
        if failed is not None:
            raise failed
        self._balance(len(chunks[0]), t_mine, t_workers, len(requests))
        return [v for part in parts for v in part]

    def _split(self, requests: list[ViewRequest]) -> list[list[ViewRequest]]:
        """This process's chunk (``share`` of the agents), then the workers' equal chunks."""
        n = min(self.n, len(requests) - 1)
        first = min(max(1, round(self.share * len(requests))), len(requests) - n)
        rest = requests[first:]
        size = -(-len(rest) // n)
        return [requests[:first]] + [rest[i : i + size] for i in range(0, len(rest), size)]

    def _balance(self, n_mine: int, t_mine: float, t_workers: list[float], n_all: int) -> None:
        """Move this process's share toward the split at which it ends its chunk when the
        slowest worker ends its own (at this step's rates per agent)."""
        n_rest = n_all - n_mine
        if n_mine < 1 or n_rest < 1 or t_mine <= 0 or not t_workers or max(t_workers) <= 0:
            return
        a = t_mine / n_mine  # s per agent here
        b = max(t_workers) / (n_rest / len(t_workers))  # s per agent on the slowest worker
        target = (b / len(t_workers)) / (a + b / len(t_workers))
        self.share += 0.5 * (min(max(target, 0.05), 0.95) - self.share)

    def _send(self, w: _Worker, static: np.ndarray | None, msg: tuple) -> None:
        try:
            if w.static is not static:
                w.conn.send(("static", static))
                w.static = static
            w.conn.send(msg)
        except (BrokenPipeError, OSError) as err:
            self._restart(w)
            raise ViewWorkerError(f"view worker {w.proc.name} was lost ({err}); started afresh") from None

    def _receive(self, k: int, w: _Worker) -> tuple[list[AgentView], float]:
        try:
            if not w.conn.poll(REPLY_TIMEOUT_S):
                self._restart(w)
                raise ViewWorkerError(f"view worker {k} gave no answer in {REPLY_TIMEOUT_S:.0f} s; started afresh")
            status, reply = w.conn.recv()
            if status != "ok":
                raise ViewWorkerError(f"view worker {k} failed:\n{reply}")
            if reply.new_arena:
                fd = recv_handle(w.conn)
                try:
                    w.maps[reply.arena] = mmap.mmap(fd, 0, flags=mmap.MAP_SHARED | mmap.MAP_POPULATE)
                finally:
                    os.close(fd)
            w.free.discard(reply.arena)
            views = read_views(reply, w.maps[reply.arena], lambda: w.free.add(reply.arena))
            return views, reply.busy_s
        except (EOFError, OSError) as err:
            code = w.proc.exitcode
            self._restart(w)
            raise ViewWorkerError(f"view worker {k} was lost (exit code {code}, {err!r}); started afresh") from None

    def _restart(self, w: _Worker) -> None:
        """A new process in ``w``'s place (views still leased from the old one stay valid)."""
        k = self._workers.index(w)
        w.stop(timeout_s=0.5)
        self._workers[k] = _Worker.start(self._ctx, k)
