"""Markdown tables of cp-eval's results: Table I's layout, beside the paper, per variant.

Pure formatting of the result dicts ``run_evaluation`` returns, kept apart from the CLI so the
tables read the same wherever they are written (cp-eval's table.md, the multi-scenario summary).
"""

from __future__ import annotations

import numpy as np

from .metrics import METRICS

# the paper's Table I (beyond-line-of-sight.tex, §IV), noise 0 / 1 / 2 m
PAPER_TABLE = {
    "ego": {
        "0": (0.236, 0.817, 0.939, 0.996, 0.989),
        "1": (0.236, 0.782, 0.814, 0.982, 0.986),
        "2": (0.235, 0.723, 0.742, 0.980, 0.984),
    },
    "cp3": {
        "0": (0.643, 0.917, 0.831, 0.988, 0.995),
        "1": (0.643, 0.859, 0.754, 0.983, 0.993),
        "2": (0.642, 0.802, 0.678, 0.978, 0.988),
    },
    "cp6": {
        "0": (0.856, 0.938, 0.875, 0.992, 0.996),
        "1": (0.856, 0.874, 0.785, 0.987, 0.993),
        "2": (0.855, 0.808, 0.702, 0.981, 0.990),
    },
}
NAMES = {"ego": "Ego only (1)", "cp3": "CP (3 agents)", "cp6": "CP (6 agents)"}
HEAD = {
    "fov": "FoV",
    "occ_recall": "Occ. Recall",
    "occ_precision": "Occ. Precision",
    "unocc_recall": "Unocc. Recall",
    "unocc_precision": "Unocc. Precision",
}


def format_table(table: dict, noises: list[str], title: str = "", agents: dict | None = None) -> str:
    cols = list(METRICS)
    head1 = "| Configuration | " + " | ".join(f"{HEAD[m]} " + " / ".join(f"{n} m" for n in noises) for m in cols) + " |"
    lines = [title, ""] if title else []
    # one column per (metric, noise), grouped like Table I
    h = "| Configuration | " + " | ".join(f"{HEAD[m]} {n} m" for m in cols for n in noises) + " |"
    sep = "|---|" + "|".join("---:" for _ in cols for _ in noises) + "|"
    lines += [h, sep]
    for cfg in table:
        row = [config_name(cfg, agents)] + [_f(table[cfg].get(n, {}).get(m)) for m in cols for n in noises]
        lines.append("| " + " | ".join(row) + " |")
    del head1
    return "\n".join(lines) + "\n"


def config_name(cfg: str, agents: dict | None = None) -> str:
    """``ego (1 agent)``, ``cp3 (3.0 agents)``: the mean number of agents actually fused."""
    if not agents or cfg not in agents:
        return NAMES.get(cfg, cfg)
    n = agents[cfg]
    return f"{cfg} ({n:.1f} agent{'s' if abs(n - 1) > 0.05 else ''})"


def _f(x) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.3f}"


def own_footprint_table(table: dict, noises: list[str]) -> str:
    """Occupied recall / precision with and without the fused agents' own footprints (mean ± per-ego std)."""
    lines = [
        "| Configuration | noise | occ. R | occ. P | occ. R excl. own | occ. P excl. own |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for cfg in table:
        for n in noises:
            c = table[cfg].get(n, {})
            sp = c.get("spread", {})
            cells = [
                f"{_f(c.get(m))} ± {_f(sp.get(m))}"
                for m in ("occ_recall", "occ_precision", "occ_recall_xown", "occ_precision_xown")
            ]
            lines.append(f"| {NAMES.get(cfg, cfg)} | {n} m | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def comparison_table(table: dict) -> str:
    """Ours beside the paper at 0 / 1 / 2 m (rows: configuration × source)."""
    noises = [n for n in ("0", "1", "2") if all(n in table[c] for c in table)]
    lines = [
        "| Configuration | source | " + " | ".join(f"{HEAD[m]} {n} m" for m in METRICS for n in noises) + " |",
        "|---|---|" + "|".join("---:" for _ in METRICS for _ in noises) + "|",
    ]
    for cfg in table:
        lines.append(
            f"| {NAMES.get(cfg, cfg)} | ours | "
            + " | ".join(_f(table[cfg][n][m]) for m in METRICS for n in noises)
            + " |"
        )
        if cfg in PAPER_TABLE:
            lines.append(
                "| | paper | "
                + " | ".join(f"{PAPER_TABLE[cfg][n][i]:.3f}" for i, _ in enumerate(METRICS) for n in noises)
                + " |"
            )
    return "\n".join(lines) + "\n"


def extension_table(res: dict, noise: str = "2") -> str:
    """Every variant's six-agent (and ego) scores at one noise level, against the baseline."""
    lines = [
        f"| variant (σ = {noise} m) | config | " + " | ".join(HEAD[m] for m in METRICS) + " |",
        "|---|---|" + "|".join("---:" for _ in METRICS) + "|",
    ]
    for v, d in res["variants"].items():
        for cfg in d["table"]:
            cell = d["table"][cfg].get(noise)
            if cell is None:
                continue
            lines.append(f"| {v} | {cfg} | " + " | ".join(_f(cell[m]) for m in METRICS) + " |")
    return "\n".join(lines) + "\n"
