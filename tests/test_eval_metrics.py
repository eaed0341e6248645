"""Metric functions against hand-computed grids, and the AUC aggregation on known series."""

import math

import numpy as np
import pytest

from cp_fusion_server.core.evidence import log_ratio_table, soft_bins, soft_evidence
from sim_bridge.evaluate.metrics import auc, confusion, frame_metrics


def _grids():
    # 3x4 grid. aoi: all but the last column. seen: first two rows.
    aoi = np.array([[1, 1, 1, 0], [1, 1, 1, 0], [1, 1, 1, 0]], bool)
    seen = np.array([[1, 1, 1, 1], [1, 1, 1, 1], [0, 0, 0, 0]], bool)
    truth = np.array([[1, 1, 0, 1], [0, 0, 0, 0], [1, 0, 0, 0]], bool)
    prob = np.array([[0.9, 0.2, 0.7, 0.9], [0.1, 0.5, 0.3, 0.9], [0.9, 0.9, 0.1, 0.1]], np.float32)
    return prob, truth, seen, aoi


def test_confusion_counts_by_hand():
    c = confusion(*_grids())
    # evaluated cells: rows 0-1, cols 0-2 (6 cells); (1,1) is exactly 0.5 -> unknown
    # (0,0) p.9 T -> tp; (0,1) p.2 T -> fn; (0,2) p.7 F -> fp; (1,0) p.1 F -> tn; (1,2) p.3 F -> tn
    assert c == {"aoi": 9, "seen": 6, "unknown": 1, "tp": 1, "fp": 1, "fn": 1, "tn": 2}


def test_frame_metrics_by_hand():
    m = frame_metrics(*_grids())
    assert m["fov"] == pytest.approx(6 / 9)
    assert m["occ_recall"] == pytest.approx(1 / 2)
    assert m["occ_precision"] == pytest.approx(1 / 2)
    assert m["unocc_recall"] == pytest.approx(2 / 3)
    assert m["unocc_precision"] == pytest.approx(2 / 3)
    assert m["unknown"] == pytest.approx(1 / 6)


def test_perfect_and_empty_cases():
    truth = np.zeros((5, 5), bool)
    truth[1:3, 1:3] = True
    aoi = np.ones((5, 5), bool)
    seen = np.ones((5, 5), bool)
    prob = np.where(truth, 0.97, 0.03).astype(np.float32)
    m = frame_metrics(prob, truth, seen, aoi)
    assert all(m[k] == 1.0 for k in ("fov", "occ_recall", "occ_precision", "unocc_recall", "unocc_precision"))
    # nothing occupied in truth and nothing predicted occupied: both occupied scores undefined
    m = frame_metrics(np.full((5, 5), 0.1, np.float32), np.zeros((5, 5), bool), seen, aoi)
    assert math.isnan(m["occ_recall"]) and math.isnan(m["occ_precision"])
    assert m["unocc_recall"] == 1.0
    # unseen everywhere: fov 0, everything else undefined
    m = frame_metrics(prob, truth, np.zeros((5, 5), bool), aoi)
    assert m["fov"] == 0.0 and math.isnan(m["unocc_precision"])


def test_cells_outside_aoi_or_fov_do_not_count():
    truth = np.zeros((4, 4), bool)
    prob = np.full((4, 4), 0.9, np.float32)  # everything claimed occupied...
    aoi = np.zeros((4, 4), bool)
    aoi[0, 0] = True
    truth[0, 0] = True
    seen = np.ones((4, 4), bool)
    m = frame_metrics(prob, truth, seen, aoi)
    assert m["occ_precision"] == 1.0  # ...but only the AOI cell is scored


def test_auc_known_series():
    t = np.array([0.0, 1.0, 2.0, 4.0])
    v = np.array([0.0, 1.0, 1.0, 0.0])
    # trapezoids: 0.5 + 1 + 1 = 2.5 over 4 s
    assert auc(t, v) == pytest.approx(2.5 / 4)
    # constant series -> its value; linear ramp -> its mean
    assert auc(np.arange(10.0), np.full(10, 0.3)) == pytest.approx(0.3)
    assert auc(np.linspace(0, 1, 11), np.linspace(0, 1, 11)) == pytest.approx(0.5)


def test_auc_nan_single_and_order():
    assert auc([0, 1, 2], [1.0, float("nan"), 0.0]) == pytest.approx(0.5)  # NaN dropped
    assert auc([3.0], [0.7]) == pytest.approx(0.7)
    assert math.isnan(auc([0, 1], [float("nan")] * 2))
    assert auc([2, 0, 1], [0.0, 0.0, 1.0]) == pytest.approx(0.5)  # sorted by time first


def test_soft_evidence_limits():
    lab = np.zeros((21, 21), np.uint8)
    lab[:, :] = 1
    lab[8:13, 8:13] = 2
    lab[0, 0] = 0
    p11, p10 = 0.9, 0.1
    hard = soft_evidence(lab, 0.0, p11, p10)
    assert hard[10, 10] == pytest.approx(math.log(9))
    assert hard[0, 5] == pytest.approx(math.log(1 / 9))
    assert hard[0, 0] == 0.0  # invisible: no information
    soft = soft_evidence(lab, 2.0, p11, p10)
    assert 0 < soft[10, 10] < hard[10, 10]  # the centre of a claim is less sure
    assert hard[8, 6] < soft[8, 6] < 0  # free next to a claim is softened toward 0
    assert soft[20, 20] == pytest.approx(math.log(1 / 9), abs=1e-3)  # far away: unchanged


def test_calibrated_soft_evidence_mechanics():
    NB_Q = 10
    lab = np.ones((21, 21), np.uint8)
    lab[8:13, 6:15] = 2  # one perceived box
    lab[0, :] = 0  # an invisible row
    hard = soft_bins(lab, 0.0, NB_Q)
    assert hard[0, 3] == -1 and hard[20, 20] == 0 and hard[10, 10] == 2 * NB_Q - 1  # q exactly 0 / 1
    b = soft_bins(lab, 2.0, NB_Q)
    assert b[0, 3] == -1
    assert NB_Q <= b[8, 6] < b[10, 10] <= 2 * NB_Q - 1  # box corner less sure than its centre
    assert 0 < b[7, 10] < NB_Q and b[20, 20] == 0  # free beside the box: q > 0; far: q = 0
    # counts per bin: truth occupied / truth free
    n1 = np.zeros(2 * NB_Q, int)
    n0 = np.zeros(2 * NB_Q, int)
    n1[NB_Q:] = 10 * np.arange(1, NB_Q + 1)  # occupied claims: surer toward box centres
    n0[NB_Q:] = 10 * np.arange(NB_Q, 0, -1)
    n1[0], n0[0] = 10, 900  # free far from boxes
    n1[3], n0[3] = 20, 10  # free beside boxes: often a misplaced car
    t = log_ratio_table(n1, n0, NB_Q, pooled_free=False)
    assert t[2 * NB_Q - 1] > t[NB_Q + 5] > t[0] and t[3] > 0 and np.all(np.diff(t[NB_Q:]) > 0)
    tp = log_ratio_table(n1, n0, NB_Q, pooled_free=True)
    assert np.allclose(tp[:NB_Q], tp[0]) and tp[0] < 0 and np.allclose(tp[NB_Q:], t[NB_Q:])
    ev = np.where(b >= 0, tp[np.maximum(b, 0)], 0.0)
    assert ev[0, 3] == 0.0 and ev[20, 20] == pytest.approx(tp[0]) and ev[7, 10] == pytest.approx(tp[0])
    assert ev[10, 10] == pytest.approx(tp[b[10, 10]]) and ev[10, 10] > ev[8, 6]
