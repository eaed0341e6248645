"""``cp-bench fusion``'s kernel table: each of the core's rewritten hot kernels against the way
it was computed before (kept here and in ``cp_bench.kernels_prev``), on the data of a benchmark
step, with the check that both give the same bits.

Each row: the previous way (kept here as the reference), the current one, the ratio of their
minimum times over a few repeats, and whether the outputs are identical (byte for byte).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from functools import partial

import numpy as np

from cp_fusion_server.core import FusionCore, GridSpec
from cp_fusion_server.core.bayes import LabelCounts, count_labels
from cp_fusion_server.core.bayes import accumulate as _accumulate
from cp_fusion_server.core.consensus import mutual_links
from cp_fusion_server.core.evidence import soft_evidence, soft_increment
from cp_fusion_server.core.fov import INVISIBLE, visible_cells
from cp_fusion_server.core.fov_geometry import ViewRequest, gather_boxes
from cp_fusion_server.core.localization import wrap_angle
from cp_fusion_server.core.rays import pair_first_hits, polar_table
from cp_fusion_server.core.reliability import agents_by_cell, conflict_entries, sorted_unique
from cp_fusion_server.presets import paper_config
from cp_schemas import codec
from cp_schemas.geometry.boxes import box_spans

from .kernels_prev import box_spans_gather, first_hit_inputs, mutual_links_lexsort, pair_first_hits_gather


def _best(fn: Callable[[], object], repeats: int) -> float:
    t = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t = min(t, time.perf_counter() - t0)
    return t


def _same(a: object, b: object) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()
    return a == b


def _row(name: str, before: Callable[[], object], after: Callable[[], object], repeats: int = 5) -> dict:
    same = _same(before(), after())
    t0, t1 = _best(before, repeats), _best(after, repeats)
    return {"kernel": name, "before_s": t0, "after_s": t1, "ratio": t0 / t1 if t1 else math.inf, "identical": same}


def _soft_before(labels: np.ndarray) -> np.ndarray:
    ev = soft_increment((labels == 2).astype(np.float32).astype(np.float64), 0.9, 0.1)
    ev[labels == INVISIBLE] = 0.0
    return ev


def _accumulate_all(views: list, shape: tuple[int, int], numpy_add: bool) -> np.ndarray:
    lo = np.zeros(shape)
    for v in views:
        inc = soft_evidence(v.labels, 0.0, 0.9, 0.1)
        if numpy_add:
            lo[v.window] += inc
        else:
            _accumulate(lo[v.window], inc)
    return lo


def kernel_rows(scene: Callable[..., list], seed: int = 0) -> list[dict]:
    """The rows, on one step of 100 agents on 1000² (and its agents' particles and CPMs)."""
    from .e2e_agents import make_agents

    spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=1000, height=1000)
    core = FusionCore(paper_config(spec, seed=seed))
    out = core.step(0, scene(spec, 100, seed=seed))
    views = out.views
    counts = count_labels(spec, views)
    angles = np.random.default_rng(seed).uniform(-4.0, 4.0, (300, 256))  # a filter bank's yaw residuals
    payload = codec.encode(make_agents([1], (0.0, 0.0, 400.0, 400.0), seed)[0].cpm(0.0, 0, 0))
    labels = max((v.labels for v in views), key=lambda a: a.size)
    found = conflict_entries(views, counts)
    assert found is not None, "the 1000² step has conflict cells"
    _cr, _cc, cell, agent, is_o = found
    f_agent, f_cell = agent[~is_o], cell[~is_o]
    ego = np.random.default_rng(seed).permutation(np.repeat(np.arange(20_000) * 37, 2)[:20_000])
    return _geometry_rows(scene, seed) + [
        _row(
            f"free entries by cell ({len(f_cell):,})",
            lambda: f_agent[np.argsort(f_cell, kind="stable")],
            lambda: agents_by_cell(f_agent, f_cell, len(views)),
        ),
        _row("distinct contested ego cells (20 000)", lambda: np.unique(ego), lambda: sorted_unique(ego)),
        _row(
            "wrap_angle, 300 x 256 particles",
            lambda: (angles + np.pi) % (2 * np.pi) - np.pi,
            lambda: wrap_angle(angles),
        ),
        _row(
            "soft increments, one 501² window",
            lambda: _soft_before(labels),
            lambda: soft_evidence(labels, 0.0, 0.9, 0.1),
        ),
        _row(
            "soft sum of 100 windows on 1000²",
            lambda: _accumulate_all(views, spec.shape, True),
            lambda: _accumulate_all(views, spec.shape, False),
            3,
        ),
        _row("occupied cells of the counts", lambda: np.flatnonzero(counts.n_occ), lambda: _occ_flat(counts)),
        _row(
            "duplicate-key check, 2.6 kB CPM (x100)",
            lambda: _repeat(_exact_duplicates, payload),
            lambda: _repeat(codec.reject_duplicate_keys, payload),
        ),
    ]


def _requests(spec: GridSpec, agents: list) -> list[ViewRequest]:
    """The agents' view requests as the core builds them (reported poses, one sensor each)."""
    return [
        ViewRequest(
            a.station_id,
            np.array([a.x, a.y, a.yaw]),
            a.sensor_list(),
            a.objects[:, [0, 1, 4, 5, 6]],
            (a.length, a.width),
        )
        for a in agents
    ]


def _geometry_rows(scene: Callable[..., list], seed: int) -> list[dict]:
    """The FoV's batched geometry, on one step of 100 agents on 500² (dense: the boxes are near,
    their angular spans wide) and on 1000²."""
    rows = []
    for n in (500, 1000):
        spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=n, height=n)
        requests = _requests(spec, scene(spec, 100, seed=seed))
        cap, args = first_hit_inputs(spec, requests)
        rows.append(
            _row(
                f"first hits on boxes, 100 agents on {n}²",
                partial(_lowered, pair_first_hits_gather, cap, args),
                partial(_lowered, pair_first_hits, cap, args),
            )
        )
    table = polar_table(int(math.ceil(50.0 / spec.resolution)))
    h_q = table.quantize_hits(_lowered(pair_first_hits, cap, args)).reshape(-1, table.n_bins)
    rows.append(
        _row(
            f"visible cells of {len(h_q)} windows of {table.dist_q.shape[0]}²",
            lambda: [table.dist_q <= h.take(table.bin_q, mode="wrap") for h in h_q],
            lambda: [visible_cells(table.dist_q, table.bin_q, h) for h in h_q],
            3,
        )
    )
    b = gather_boxes(spec, requests, 0.0)
    rows.append(
        _row(
            f"box row spans, {len(b.boxes)} boxes on 1000²",
            lambda: box_spans_gather(spec, b.boxes, 0.0),
            lambda: np.concatenate(box_spans(spec, b.boxes, 0.0)),
        )
    )
    dense = scene(GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=500, height=500), 100, seed=seed)
    px = np.concatenate([a.objects[:, 0] for a in dense] + [np.array([a.x for a in dense])])
    py = np.concatenate([a.objects[:, 1] for a in dense] + [np.array([a.y for a in dense])])
    po = np.concatenate([np.full(len(a.objects), i) for i, a in enumerate(dense)] + [np.arange(len(dense))])
    rows.append(
        _row(
            f"box consensus links, {len(px):,} boxes on 500²",
            lambda: mutual_links_lexsort(px, py, po, 2.0),
            lambda: mutual_links(px, py, po, 2.0),
        )
    )
    return rows


def _lowered(fn: Callable[..., None], cap: np.ndarray, args: tuple) -> np.ndarray:
    hit = cap.copy()
    fn(hit, *args)
    return hit


def _occ_flat(counts: LabelCounts) -> np.ndarray:
    counts._occ_flat = None  # type: ignore[assignment]  # recomputed: the cache would time nothing
    return counts.occ_flat


def _repeat(check: Callable[[bytes], None], payload: bytes, n: int = 100) -> bool:
    for _ in range(n):
        check(payload)
    return True


def _exact_duplicates(payload: bytes) -> None:
    json.loads(payload, object_pairs_hook=codec.no_duplicates)


def print_rows(rows: list[dict]) -> None:
    print("kernels (previous way -> now, minimum of repeats, same bits?):")
    for r in rows:
        print(
            f"  {r['kernel']:<40} {r['before_s'] * 1e3:9.3f} -> {r['after_s'] * 1e3:8.3f} ms  "
            f"x{r['ratio']:.1f}  identical: {r['identical']}"
        )
