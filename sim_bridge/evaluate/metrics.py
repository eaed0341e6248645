"""Per-frame metrics (paper §IV) and their AUC aggregation over time. Pure numpy.

Definitions, per frame, for one configuration (a set of fused agents):

* ``aoi``  – area of interest (bool grid): the drivable road surface of the evaluated region
  (see ``aoi.py``).
* ``seen`` – the configuration's joint FoV: cells labelled (free or occupied) by at least one
  of its agents (``FusionOutput.joint_fov``).
* ``fov`` coverage = |seen ∩ aoi| / |aoi|.
* Classification of the fused probability p: p > 0.5 occupied, p < 0.5 free, p == 0.5 unknown.
  **Tie rule**: unknown cells (exactly 0.5: never observed, or perfectly balanced evidence) are
  excluded from all four scores below (they are neither a claim of occupied nor of free); their
  share of the seen area is reported as ``unknown``.
* Over E = seen ∩ aoi ∩ decided, with truth T (bool, occupied):
  occ_recall = |occ ∩ T| / |T|, occ_precision = |occ ∩ T| / |occ|,
  unocc_recall = |free ∩ ¬T| / |¬T|, unocc_precision = |free ∩ ¬T| / |free|.
  A score whose denominator is empty in a frame is NaN for that frame (skipped by ``auc``).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "METRICS",
    "OWN_EXCLUDED",
    "COUNT_KEYS",
    "frame_metrics",
    "auc",
    "confusion",
    "metrics_from_counts",
    "row_metrics",
]

METRICS = ("fov", "occ_recall", "occ_precision", "unocc_recall", "unocc_precision")
#: the same scores with the fused agents' own footprints left out of the scored cells
#: (an agent's footprint is occupied in its own labels: a true positive it always gets)
OWN_EXCLUDED = ("occ_recall_xown", "occ_precision_xown", "unocc_recall_xown", "unocc_precision_xown")
COUNT_KEYS = ("aoi", "seen", "unknown", "tp", "fp", "fn", "tn")


def _ratio(a: int, b: int) -> float:
    return float(a) / float(b) if b > 0 else float("nan")


def confusion(prob: np.ndarray, truth: np.ndarray, seen: np.ndarray, aoi: np.ndarray) -> dict[str, int]:
    """Cell counts of one frame: aoi, seen, unknown, tp, fp, fn, tn (see module docstring)."""
    prob = np.asarray(prob)
    truth = np.asarray(truth).astype(bool)
    seen = np.asarray(seen).astype(bool)
    aoi = np.asarray(aoi).astype(bool)
    if not (prob.shape == truth.shape == seen.shape == aoi.shape):
        raise ValueError("prob, truth, seen and aoi must have one shape")
    region = seen & aoi
    occ = (prob > 0.5) & region
    free = (prob < 0.5) & region
    return {
        "aoi": int(np.count_nonzero(aoi)),
        "seen": int(np.count_nonzero(region)),
        "unknown": int(np.count_nonzero(region & (prob == 0.5))),
        "tp": int(np.count_nonzero(occ & truth)),
        "fp": int(np.count_nonzero(occ & ~truth)),
        "fn": int(np.count_nonzero(free & truth)),
        "tn": int(np.count_nonzero(free & ~truth)),
    }


def metrics_from_counts(c: dict[str, int]) -> dict[str, float]:
    """The five scores (and ``unknown`` share) from ``confusion`` counts."""
    return {
        "fov": _ratio(c["seen"], c["aoi"]),
        "occ_recall": _ratio(c["tp"], c["tp"] + c["fn"]),
        "occ_precision": _ratio(c["tp"], c["tp"] + c["fp"]),
        "unocc_recall": _ratio(c["tn"], c["tn"] + c["fp"]),
        "unocc_precision": _ratio(c["tn"], c["tn"] + c["fn"]),
        "unknown": _ratio(c["unknown"], c["seen"]),
    }


def row_metrics(row) -> dict[str, float]:
    """The scores of one ``confusion_row`` (with own footprints, then ``*_xown`` without)."""
    n = len(COUNT_KEYS)
    m = metrics_from_counts(dict(zip(COUNT_KEYS, (int(x) for x in row[:n]))))
    if len(row) >= 2 * n:
        x = metrics_from_counts(dict(zip(COUNT_KEYS, (int(v) for v in row[n : 2 * n]))))
        m.update({f"{k}_xown": x[k] for k in ("occ_recall", "occ_precision", "unocc_recall", "unocc_precision")})
    return m


def frame_metrics(prob: np.ndarray, truth: np.ndarray, seen: np.ndarray, aoi: np.ndarray) -> dict[str, float]:
    """FoV coverage, occupied/unoccupied recall and precision of one frame."""
    return metrics_from_counts(confusion(prob, truth, seen, aoi))


def auc(t_s: np.ndarray, values: np.ndarray) -> float:
    """Time-normalised area under a metric curve: ∫ v dt / (t_last − t_first), trapezoids.

    NaN samples are dropped first (the curve is integrated over the frames where the metric is
    defined, normalised by their span). One valid sample: its value. None: NaN.
    """
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if t.shape != v.shape:
        raise ValueError("t and values must have one length")
    ok = np.isfinite(v) & np.isfinite(t)
    t, v = t[ok], v[ok]
    if len(v) == 0:
        return float("nan")
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    if len(v) == 1 or t[-1] <= t[0]:
        return float(v.mean())
    area = float(np.sum((v[1:] + v[:-1]) * np.diff(t)) / 2.0)
    return area / float(t[-1] - t[0])
