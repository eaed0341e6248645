"""The straightforward references ``cp-bench fusion`` compares the core with on small cases:
per-ray Bresenham in pure Python for the FoV (``reference_fov``, also the FoV tests' reference),
and the per-pair expansion for the reliability checks' agent-vs-agent table (dense case)."""

from __future__ import annotations

import math
import time

import numpy as np

from cp_fusion_server.core import (
    VISIBLE_FREE,
    VISIBLE_OCCUPIED,
    FusionCore,
    GridSpec,
    Sensor,
    compute_view,
    rasterize_boxes,
)
from cp_fusion_server.core.bayes import count_labels
from cp_fusion_server.core.reliability import conflict_entries, cooccurrence, pairwise_table
from cp_fusion_server.presets import paper_config

from .scenes import synthetic_scene


def reference_fov(spec: GridSpec, x: float, y: float, sensor_range: float, boxes: np.ndarray) -> np.ndarray:
    """Straightforward FoV: cast one ray per angle bin with Bresenham, cell by cell, in Python."""
    occ = rasterize_boxes(spec, boxes)
    out = np.zeros(spec.shape, dtype=np.uint8)
    r0, c0 = (int(v) for v in spec.world_to_cell(x, y))
    radius = int(math.ceil(sensor_range / spec.resolution))
    n_rays = int(math.ceil(2 * math.pi * radius))
    h, w = spec.shape
    occl = occ.tolist()
    lab = out.tolist()
    for i in range(n_rays):
        a = -math.pi + (i + 0.5) * 2 * math.pi / n_rays
        r1 = r0 + int(round(radius * math.sin(a)))
        c1 = c0 + int(round(radius * math.cos(a)))
        dr, dc = abs(r1 - r0), abs(c1 - c0)
        sr, sc = (1 if r1 > r0 else -1), (1 if c1 > c0 else -1)
        err = dc - dr
        r, c = r0, c0
        while True:
            if not (0 <= r < h and 0 <= c < w) or (r - r0) ** 2 + (c - c0) ** 2 > radius * radius:
                break
            if occl[r][c]:
                lab[r][c] = VISIBLE_OCCUPIED
                break
            if lab[r][c] == 0:
                lab[r][c] = VISIBLE_FREE
            if r == r1 and c == c1:
                break
            e2 = 2 * err
            if e2 > -dr:
                err -= dr
                c += sc
            if e2 < dc:
                err += dc
                r += sr
    return np.array(lab, dtype=np.uint8)


def compare_reference(seed: int = 0) -> dict[str, float]:
    """Time the reference and the core's FoV on one agent (500² grid, 30 objects, 50 m)."""
    spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=500, height=500)
    agent = synthetic_scene(spec, 1, seed=seed)[0]
    boxes = agent.objects[:, [0, 1, 4, 5, 6]]
    t_ref = math.inf
    for _ in range(2):  # minimum of runs: the least disturbed on a shared machine
        t0 = time.perf_counter()
        ref = reference_fov(spec, agent.x, agent.y, 50.0, boxes)
        t_ref = min(t_ref, time.perf_counter() - t0)
    sensors = [Sensor(2 * math.pi, 50.0)]
    pose = np.array([agent.x, agent.y, agent.yaw])
    compute_view(spec, 1, pose, sensors, boxes)  # warm the polar table cache
    t_core = math.inf
    for _ in range(20):
        t0 = time.perf_counter()
        view = compute_view(spec, 1, pose, sensors, boxes)
        t_core = min(t_core, time.perf_counter() - t0)
    lab = view.full_labels(spec)
    # free space is comparable; the core also marks claimed (possibly hidden) footprints occupied
    union = (ref == VISIBLE_FREE) | (lab == VISIBLE_FREE)
    agree = float(
        np.count_nonzero((ref == VISIBLE_FREE) & (lab == VISIBLE_FREE)) / max(int(np.count_nonzero(union)), 1)
    )
    return {"reference_s": t_ref, "core_s": t_core, "speedup": t_ref / t_core, "visible_agreement": agree}


def compare_pair_tables(seed: int = 0) -> dict:
    """The agent-vs-agent disagreement table of one dense step (100 agents on 500²) both exact
    ways: the per-pair expansion (the previous release's only way) and the matrix product."""
    spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=500, height=500)
    out = FusionCore(paper_config(spec, seed=seed)).step(0, synthetic_scene(spec, 100, seed=seed))
    found = conflict_entries(out.views, count_labels(spec, out.views))
    assert found is not None, "the dense scene has conflict cells"
    cr, _cc, cell, agent, is_o = found
    k, n_c = len(out.views), len(cr)
    n_f = np.bincount(cell[~is_o], minlength=n_c)
    t_ref = t_core = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        order = np.argsort(cell[~is_o], kind="stable")
        f_start = np.concatenate([[0], np.cumsum(n_f)])
        ref = pairwise_table(agent[is_o], cell[is_o], agent[~is_o][order], f_start, n_f, k)
        t_ref = min(t_ref, time.perf_counter() - t0)
        t0 = time.perf_counter()
        (mine,) = cooccurrence(agent[~is_o], cell[~is_o], k, n_c, (agent[is_o], cell[is_o]))
        t_core = min(t_core, time.perf_counter() - t0)
    pairs = int(n_f[cell[is_o]].sum())
    return {
        "reference_s": t_ref,
        "core_s": t_core,
        "speedup": t_ref / t_core,
        "pairs": pairs,
        "identical": bool(np.array_equal(ref, mine)),
    }
