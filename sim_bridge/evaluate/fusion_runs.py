"""Fusion runs: one ``FusionCore`` over a whole run for one (variant, noise, agent set), scored
per frame; spread over ``--jobs`` forkserver worker processes."""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import dataclass

import numpy as np

from cp_fusion_server.core import FusionCore
from cp_fusion_server.core.evidence import EvidenceTable
from sim_bridge.world.truth import truth_grid

from .metrics import COUNT_KEYS, confusion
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


def fuse_run(state: RunState, task: tuple) -> tuple:
    """One fusion run: (variant, noise, members, snapshot_step|None) -> per-frame counts
    (``COUNT_KEYS`` with the fused agents' own footprints, then the same without them)."""
    variant, noise, mem, snap_step = task
    world, p = state.world, state.params
    v = variant_setup(variant)
    views = state.views[(float(noise), v.misbehave)]
    core = FusionCore(fusion_config(world, p, variant, state.tables), static_occluders=world.static)
    delay = int(round(v.delay_ms / 1000.0 / world.step_s))
    steps = fusion_steps(p, len(world.tables))
    gx0, gy0, gx1, gy1 = world.spec.extent
    counts = np.full((len(steps), 2 * len(COUNT_KEYS)), -1, dtype=np.int64)
    snap = None
    step_ns = int(round(world.step_s * 1e9))
    for j, k in enumerate(steps):
        src = k - delay
        if src < 0:
            continue
        # agents off the fusion grid (AOI box + sensor range) cannot see any AOI cell: the
        # fusion region ignores them (as a regional live server would)
        agents = [
            views[src][s]
            for s in mem
            if s in views[src] and world.present[s][k] and gx0 <= views[src][s].x < gx1 and gy0 <= views[src][s].y < gy1
        ]
        if not agents:
            continue
        out = core.step((k + 1) * step_ns, agents)
        prob = out.probability[world.crop]
        seen = out.joint_fov[world.crop]
        own = own_footprints(world, k, out.station_ids)
        counts[j] = confusion_row(prob, world.truth[k], seen, world.aoi, own)
        if snap_step is not None and k == snap_step:
            snap = snapshot(world, k, prob, seen, out)
    return task, counts, snap


def own_footprints(world: World, k: int, stations: list[int]) -> np.ndarray:
    """The true footprints of the fused agents at step ``k`` (bool, the AOI crop)."""
    t = world.tables[k]
    sel = t[np.isin(t["station_id"], stations) & t["connected"]]
    return truth_grid(sel, world.spec)[world.crop].astype(bool)


def confusion_row(prob: np.ndarray, truth: np.ndarray, seen: np.ndarray, aoi: np.ndarray, own: np.ndarray) -> list[int]:
    """``COUNT_KEYS`` counts with the agents' own footprints, then without them."""
    with_own = confusion(prob, truth, seen, aoi)
    without = confusion(prob, truth, seen, aoi & ~own)
    return [with_own[k] for k in COUNT_KEYS] + [without[k] for k in COUNT_KEYS]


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


def _worker_fuse(task: tuple):
    assert _WORKER_STATE is not None and _WORKER_FN is not None
    return _WORKER_FN(_WORKER_STATE, task)


def imap_runs(state, items: list, jobs: int, fn=None):
    """``fuse_run`` over ``items``, unordered: in ``jobs`` forkserver workers (fresh processes,
    so threads this process runs — BLAS, OpenCV, Zenoh — cannot deadlock them, unlike fork),
    each receiving the run state once; in this process for one job. ``fn(state, task)`` is the
    run (default ``fuse_run``; a module-level function, so a worker can import it)."""
    fn = fn or fuse_run
    if jobs > 1 and len(items) > 1:
        ctx = mp.get_context("forkserver")
        env = {k: os.environ.get(k) for k in _THREAD_ENV}
        os.environ.update(dict.fromkeys(_THREAD_ENV, "1"))  # the workers' BLAS: one thread each
        try:
            with ctx.Pool(min(jobs, len(items)), initializer=_init_worker, initargs=(state, fn)) as pool:
                yield from pool.imap_unordered(_worker_fuse, items)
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
