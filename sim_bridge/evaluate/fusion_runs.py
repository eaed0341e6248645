"""Fusion runs: one ``FusionCore`` over a whole run for one (variant, noise, agent set), scored
per frame; spread over ``--jobs`` forkserver worker processes."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from dataclasses import dataclass, field

import numpy as np

from cp_fusion_server.core import FusionCore
from cp_fusion_server.core.evidence import EvidenceTable

from .metrics import COUNT_KEYS
from .variants import fusion_config, variant_setup
from .world import EvalParams, World, fusion_steps

__all__ = ["RunState", "fuse_run", "imap_runs", "COUNT_KEYS"]


@dataclass
class RunState:
    """What every fusion run of one evaluation reads (passed explicitly; a worker process
    receives it once, when it starts)."""

    world: World
    params: EvalParams
    views: dict[tuple[float, bool], list[dict]]  # (noise, misbehave) -> per step {station: AgentInput}
    tables: dict[str, EvidenceTable]  # calibration key -> table
    #: (variant, noise, members) -> bool per fusion step: the frames some evaluation of the run
    #: scores. A run is fused up to its last such frame (later frames cannot change a score) and
    #: only these frames are counted; a run not named here is fused and counted at every frame.
    frames: dict[tuple, np.ndarray] = field(default_factory=dict)


def fuse_run(state: RunState, task: tuple) -> tuple:
    """One fusion run: (variant, noise, members, snapshot_step|None) -> per-frame counts
    (``COUNT_KEYS`` with the fused agents' own footprints, then the same without them; −1 in
    frames not counted), the snapshot, and how many frames were fused."""
    variant, noise, mem, snap_step = task
    world, p = state.world, state.params
    v = variant_setup(variant)
    views = state.views[(float(noise), v.misbehave)]
    core = FusionCore(fusion_config(world, p, variant, state.tables), static_occluders=world.static)
    delay = int(round(v.delay_ms / 1000.0 / world.step_s))
    steps = fusion_steps(p, len(world.tables))
    need = state.frames.get((variant, float(noise), mem))
    if need is None:
        need = np.ones(len(steps), dtype=bool)
    last = max(
        int(np.flatnonzero(need)[-1]) if need.any() else -1, steps.index(snap_step) if snap_step in steps else -1
    )
    counts = np.full((len(steps), 2 * len(COUNT_KEYS)), -1, dtype=np.int64)
    snap = None
    fused = 0
    step_ns = int(round(world.step_s * 1e9))
    for j, k in enumerate(steps[: last + 1]):
        src = k - delay
        if src < 0:
            continue
        # every member present in the simulation is fused, wherever it is, as a live cp-fusion
        # fuses every station it holds: an agent off the grid labels no cell, but its filter
        # follows every report (gating on the reported position kept only the reports that
        # fell inside, which biased a newly arriving agent's filter inward by up to a σ)
        agents = [views[src][s] for s in mem if s in views[src] and world.present[s][k]]
        if not agents:
            continue
        out = core.step((k + 1) * step_ns, agents)
        fused += 1
        prob = out.probability[world.crop]
        seen = out.joint_fov[world.crop]
        if need[j]:
            own = world.truth.footprints(k, out.station_ids)
            counts[j] = confusion_row(prob, seen, world.aoi, world.truth.occupied(k), own)
        if snap_step is not None and k == snap_step:
            snap = snapshot(world, k, prob, seen, out)
    return task, counts, snap, fused


def confusion_row(prob: np.ndarray, seen: np.ndarray, aoi: np.ndarray, truth: np.ndarray, own: np.ndarray) -> list[int]:
    """``COUNT_KEYS`` counts with the agents' own footprints, then without them: exactly
    ``metrics.confusion`` over ``aoi`` and over ``aoi`` minus ``own``. ``truth`` and ``own``
    are flat indices (sorted, unique) into the grid of occupied and own-footprint cells; the
    counts on those few cells are taken by index, the rest by difference."""
    prob = np.asarray(prob)
    if not (prob.shape == np.shape(seen) == aoi.shape):
        raise ValueError("prob, seen and aoi must have one shape")
    region = np.asarray(seen, dtype=bool) & aoi
    occ = (prob > 0.5) & region
    free = (prob < 0.5) & region
    unk = (prob == 0.5) & region
    n_occ, n_free = int(np.count_nonzero(occ)), int(np.count_nonzero(free))
    tp = int(np.count_nonzero(occ.flat[truth]))
    fn = int(np.count_nonzero(free.flat[truth]))
    with_own = [int(np.count_nonzero(aoi)), int(np.count_nonzero(region)), int(np.count_nonzero(unk))]
    with_own += [tp, n_occ - tp, fn, n_free - fn]
    occ_o, free_o, t_o = occ.flat[own], free.flat[own], np.isin(own, truth, assume_unique=True)
    drop = [
        np.count_nonzero(aoi.flat[own]),
        np.count_nonzero(region.flat[own]),
        np.count_nonzero(unk.flat[own]),
        np.count_nonzero(occ_o & t_o),
        np.count_nonzero(occ_o & ~t_o),
        np.count_nonzero(free_o & t_o),
        np.count_nonzero(free_o & ~t_o),
    ]
    return with_own + [a - int(b) for a, b in zip(with_own, drop)]


def snapshot(world: World, k: int, prob: np.ndarray, seen: np.ndarray, out) -> dict:
    unc = np.abs(prob.astype(np.float32) - 0.5)
    return {
        "prob": prob.copy(),
        "truth": world.truth[k].copy(),
        "seen": seen.copy(),
        "aoi": world.aoi.copy(),
        "uncertainty": (1.0 - 2.0 * unc),
        "t_s": (k + 1) * world.step_s,
        "poses": out.poses.copy(),
        "stations": list(out.station_ids),
    }


_WORKER_STATE: RunState | None = None  # set once in each worker process by its initializer
_WORKER_FN = None  # the run function of the pool (fuse_run, or another mode's)


def _init_worker(state, fn=None) -> None:
    """Worker start: one thread for OpenCV/BLAS (the pool is the parallelism), the run state."""
    global _WORKER_STATE, _WORKER_FN
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:
        pass
    _WORKER_STATE = state
    _WORKER_FN = fn or fuse_run


def _worker_fuse(task: tuple) -> tuple:
    assert _WORKER_STATE is not None and _WORKER_FN is not None
    return _WORKER_FN(_WORKER_STATE, task), _usage()


def _usage() -> tuple[int, float, float]:
    """This process: (pid, CPU s since it started, peak RSS MB)."""
    import resource

    return os.getpid(), time.process_time(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def imap_runs(state, items: list, jobs: int, usage: dict[int, tuple[float, float]] | None = None, fn=None):
    """``fuse_run`` over ``items``, unordered: in ``jobs`` forkserver workers (fresh processes,
    so threads this process runs — BLAS, OpenCV, Zenoh — cannot deadlock them, unlike fork),
    each receiving the run state once; in this process for one job. ``usage`` receives each
    worker's pid -> (CPU s, peak RSS MB) as of its last run: a forkserver worker is no child
    this process waits for, so ``getrusage(RUSAGE_CHILDREN)`` never counts it. ``fn(state, task)``
    is the run (default ``fuse_run``; a module-level function, so a worker can import it)."""
    fn = fn or fuse_run
    if jobs > 1 and len(items) > 1:
        ctx = mp.get_context("forkserver")
        env = {k: os.environ.get(k) for k in _THREAD_ENV}
        os.environ.update(dict.fromkeys(_THREAD_ENV, "1"))  # the workers' BLAS: one thread each
        try:
            with ctx.Pool(min(jobs, len(items)), initializer=_init_worker, initargs=(state, fn)) as pool:
                for result, (pid, cpu, rss) in pool.imap_unordered(_worker_fuse, items):
                    if usage is not None:
                        usage[pid] = max(usage.get(pid, (0.0, 0.0)), (cpu, rss))
                    yield result
        finally:
            for k, v in env.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        return
    import cv2

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # one job, one core (as each worker): --jobs N means N cores
    try:
        yield from (fn(state, t) for t in items)
    finally:
        cv2.setNumThreads(threads)


_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "CP_FUSION_THREADS")
