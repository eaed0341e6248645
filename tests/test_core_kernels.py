"""The core's rewritten hot kernels give the same bits as the ways they replaced.

The previous ways are kept in ``cp_bench.kernels_prev`` (the kernel table of
``cp-bench fusion`` times them); here they are compared on random inputs chosen to reach the
edge cases: spans that wrap past the last bin, boxes round the sensor, sub-windows cut by the
grid's edge (non-contiguous slices), bands of a single row, repeated keys.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cp_bench.kernels_prev import box_spans_gather, pair_first_hits_gather
from cp_fusion_server.core import GridSpec, fov
from cp_fusion_server.core.rays import pair_first_hits, polar_table
from cp_fusion_server.core.reliability import agents_by_cell, sorted_unique
from cp_schemas.geometry.boxes import box_spans


def _pairs(rng: np.random.Generator, p: int) -> tuple:
    nb = rng.choice(np.array([16, 101, 1571, 3142]), p)
    off = np.cumsum(nb) - nb
    sx, sy = rng.uniform(-5, 5, p), rng.uniform(-5, 5, p)
    boxes = np.column_stack(
        [
            rng.uniform(-12, 12, p),
            rng.uniform(-12, 12, p),
            rng.uniform(-4, 4, p),
            rng.uniform(0.1, 8, p),
            rng.uniform(0.1, 4, p),
        ]
    )
    boxes[:4, :2] = np.column_stack([sx[:4], sy[:4]])  # round the sensor: ignored
    boxes[4:9, 0] = sx[4:9] - rng.uniform(0.5, 3, 5)  # behind the sensor: spans the ±π seam
    boxes[4:9, 1] = sy[4:9] + rng.uniform(-0.01, 0.01, 5)
    return np.zeros(int(nb.sum())), off, nb, sx, sy, boxes, rng.uniform(0, 0.5, p), 0.2


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("chunk", [7, 32768])
def test_first_hits_on_boxes_match_the_gather_way(seed: int, chunk: int, monkeypatch: pytest.MonkeyPatch) -> None:
    import cp_fusion_server.core.rays as rays

    monkeypatch.setattr(rays, "TRIPLE_CHUNK", chunk)  # many chunks, or one
    rng = np.random.default_rng(seed)
    bin_angle, off, nb, sx, sy, boxes, margin, res = _pairs(rng, 60)
    before = np.full(int(nb.sum()), 99.0)
    after = before.copy()
    pair_first_hits_gather(before, bin_angle, off, nb, sx, sy, boxes, margin, res)
    pair_first_hits(after, bin_angle, off, nb, sx, sy, boxes, margin, res)
    assert (after < 99.0).any()  # some bins were hit
    assert after.tobytes() == before.tobytes()


@pytest.mark.parametrize("band", [1, 600, 65536])
def test_window_pass_in_bands_is_the_one_pass_compare(band: int, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(fov, "BAND_CELLS", band)
    t = polar_table(60)
    rng = np.random.default_rng(band)
    h = rng.integers(0, int(t.dist_q.max()) + 2, t.n_bins).astype(np.uint16)
    for rows, cols in ((slice(None), slice(None)), (slice(5, 90), slice(0, 121)), (slice(0, 1), slice(30, 31))):
        dq, bq = t.dist_q[rows, cols], t.bin_q[rows, cols]
        want = dq <= h.take(bq, mode="wrap")
        got = fov.visible_cells(dq, bq, h)
        assert got.dtype == want.dtype and got.shape == want.shape
        assert np.array_equal(got, want)
        assert 0 < int(got.sum()) < got.size or got.size == 1


@pytest.mark.parametrize("seed", range(5))
def test_box_row_spans_match_the_gather_way(seed: int) -> None:
    rng = np.random.default_rng(seed)
    spec = GridSpec(origin_x=-20.0, origin_y=10.0, resolution=0.2, width=300, height=250)
    n = 400
    x0, y0, x1, y1 = spec.extent
    boxes = np.column_stack(
        [
            rng.uniform(x0 - 5, x1 + 5, n),
            rng.uniform(y0 - 5, y1 + 5, n),
            rng.choice(np.array([0.0, math.pi / 2, -math.pi]), n) if seed == 0 else rng.uniform(-4, 4, n),
            rng.uniform(0, 8, n),
            rng.uniform(0, 3, n),
        ]
    )
    got = np.concatenate(box_spans(spec, boxes, 0.3))
    want = box_spans_gather(spec, boxes, 0.3)
    assert len(want) > 0 and got.dtype == want.dtype and got.tobytes() == want.tobytes()


def test_sorted_unique_and_agents_by_cell_match_numpy() -> None:
    rng = np.random.default_rng(0)
    for n in (0, 1, 2, 500, 20_000):
        a = rng.integers(0, max(n // 3, 1), n)
        assert np.array_equal(sorted_unique(a), np.unique(a)) and sorted_unique(a).dtype == np.unique(a).dtype
    k, n_c = 40, 3000
    cells = [np.sort(rng.choice(n_c, int(rng.integers(0, 300)), replace=False)) for _ in range(k)]
    agent = np.repeat(np.arange(k), [len(c) for c in cells])  # agent-major, cells ascending in each
    cell = np.concatenate(cells)
    assert np.array_equal(agents_by_cell(agent, cell, k), agent[np.argsort(cell, kind="stable")])


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("table", [True, False], ids=["table", "search"])
def test_consensus_links_match_the_lexsort_way(seed: int, table: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """The mutual-nearest links of the box consensus, with its dense table and with the binary
    search it falls back to on big scenes, are the previous way's, ties included."""
    from cp_bench.kernels_prev import mutual_links_lexsort
    from cp_fusion_server.core import consensus

    monkeypatch.setattr(consensus, "DENSE_TABLE_ENTRIES", 1 << 22 if table else 0)
    rng = np.random.default_rng(seed)
    n = int(rng.integers(50, 600))
    step = [0.5, 0.25, 0.0][seed % 3]  # lattices make exact distance ties
    px, py = rng.uniform(0, 25, n), rng.uniform(0, 25, n)
    if step:
        px, py = np.round(px / step) * step, np.round(py / step) * step
    owner = rng.integers(0, int(rng.integers(2, 30)), n)
    want = mutual_links_lexsort(px, py, owner, 2.0)
    got = consensus.mutual_links(px, py, owner, 2.0)
    assert len(want[0]) > 5
    assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(got, want))
