"""Aggregation: each (variant, noise, ego, configuration) evaluation's frames -> time-normalised
AUCs, and the tables that average them over egos (with the per-ego spread)."""

from __future__ import annotations

import numpy as np

from .metrics import METRICS, OWN_EXCLUDED, auc, row_metrics

__all__ = ["SCORES", "aggregate", "tables_by_variant", "nanmean"]

#: every aggregated score: the paper's five, the tie share, and the own-footprint-free four
SCORES = METRICS + ("unknown",) + OWN_EXCLUDED


def nanmean(xs) -> float:
    a = np.array([x for x in xs if x is not None], dtype=float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if len(a) else float("nan")


def _nanspread(xs) -> float:
    """Population std over egos (NaN-free values), the per-ego spread reported beside the mean."""
    a = np.array([x for x in xs if x is not None], dtype=float)
    a = a[np.isfinite(a)]
    return float(a.std()) if len(a) > 1 else 0.0 if len(a) == 1 else float("nan")


def aggregate(
    evals: list[tuple],
    results: dict[tuple, np.ndarray],
    scored_frames: dict[int, np.ndarray],
    times: np.ndarray,
    frame_s: float,
) -> list[dict]:
    """One dict per evaluation: its AUC of every score over the ego's scored frames."""
    per_eval = []
    for v, n, e, c, mem in evals:
        counts = results[(v, n, mem)]
        sel = scored_frames[e] & (counts[:, 0] >= 0)
        series: dict[str, list[float]] = {name: [] for name in SCORES}
        for row in counts[sel]:
            fm = row_metrics(row)
            for name in SCORES:
                series[name].append(fm.get(name, float("nan")))
        agg = {name: auc(times[sel], np.array(vals)) for name, vals in series.items()}
        per_eval.append(
            {
                "variant": v,
                "noise": n,
                "ego": e,
                "config": c,
                "members": list(mem),
                "presence_s": float(sel.sum() * frame_s),
                "frames": int(sel.sum()),
                **agg,
                "_series": {"t": times[sel].tolist(), "fov": series["fov"]},
            }
        )
    return per_eval


def tables_by_variant(per_eval: list[dict], variants, configs, noises) -> dict[str, dict]:
    """variant -> config -> noise key -> score -> mean over egos (and ``spread`` -> per-ego std)."""
    out = {}
    for v in variants:
        tab: dict = {}
        for c in configs:
            tab[c] = {}
            for n in noises:
                rows = [r for r in per_eval if r["variant"] == v and r["config"] == c and r["noise"] == n]
                cell: dict[str, float | dict[str, float]] = {name: nanmean([r[name] for r in rows]) for name in SCORES}
                cell["spread"] = {name: _nanspread([r[name] for r in rows]) for name in SCORES}
                tab[c][f"{n:g}"] = cell
        out[v] = tab
    return out
