"""cp-eval --attacks: the Markdown table (figures from ``attack_eval``'s results)."""

from __future__ import annotations

from .attack_runs import SCREENED, UNSCREENED

__all__ = ["attack_markdown"]


def _pct(s: dict | None) -> str:
    if s is None:
        return "—"
    if s["n"] == 1 or s["min"] == s["max"]:
        return f"{100 * s['mean']:.1f}"
    return f"{100 * s['mean']:.1f} ({100 * s['min']:.1f}–{100 * s['max']:.1f})"


def _sec(s: dict | None) -> str:
    if s is None:
        return "never"
    if s["n"] == 1 or s["min"] == s["max"]:
        return f"{s['mean']:.1f}"
    return f"{s['mean']:.1f} ({s['min']:.1f}–{s['max']:.1f})"


def _three(row: dict, metric: str) -> str:
    vals = [row.get(f"{c}:{metric}") for c in ("honest", UNSCREENED, SCREENED)]
    return " / ".join("—" if v is None else f"{v['mean']:.2f}" for v in vals)


def attack_markdown(res: dict) -> str:
    """The detection table (means over seeds, min–max in brackets) and the no-attack figures."""
    st, summ = res["setup"], res["summary"]
    seeds = ",".join(str(s) for s in st["seeds"])
    per = res["per_seed"]
    lines = [
        "# cp-eval attacks\n",
        f"Command: `{res['command']}`  \nScenario {res['scenario']}, seeds {seeds}, {st['duration_s']:g} s each, "
        f"attack from {st['start_s']:g} s, {st['attackers']} attackers per type and seed (one per run), "
        f"localization sigma {st['noise']:g} m, windows of {st['window_steps']} steps (1 s). "
        f"Wall {res['timing_s']['wall']:.0f} s, CPU {res['timing_s']['cpu']:.0f} s.\n",
        "Detected: `AgentReliability.excluded` true in at least half of a window's steps. Rates in %, "
        "mean over seeds (min–max). Damage: occupied recall / precision on the attacked cells for "
        f"no attack / attacked ({UNSCREENED}: no screening) / attacked + screening ({SCREENED}).\n",
        "| attack | detected | detected (effective windows) | FPR honest | time to detect s | "
        "occ recall | occ precision |",
        "|---|---|---|---|---|---|---|",
    ]
    for kind in st["types"]:
        r = summ[kind]
        inst = sum(p[kind]["instances_detected"] for p in per.values())
        total = sum(p[kind]["instances"] for p in per.values())
        lines.append(
            f"| {kind} | {_pct(r['detected'])} | {_pct(r['detected_effective'])} | {_pct(r['fpr'])} | "
            f"{_sec(r['time_to_detect_s'])} ({inst}/{total}) | {_three(r, 'occ_recall')} | {_three(r, 'occ_precision')} |"
        )
    h = summ["headline"]
    lines += [
        "",
        f"**All types** (mean over types): detected {_pct(h['detected'])} %, FPR over honest agents "
        f"{_pct(h['fpr_attacked_runs'])} % in the attacked runs, {_pct(h['fpr_no_attack'])} % with no attack. "
        f"Anchor ({res['anchor']['source']}): {100 * res['anchor']['detected']:.1f} % at "
        f"{100 * res['anchor']['fpr']:.0f} % FPR; target >= {100 * res['target']['detected']:.0f} % at <= "
        f"{100 * res['target']['fpr']:.0f} %.\n",
        "## No attack: trust of honest agents and the grid\n",
        "| seed | config | mean trust | steps with trust >= 0.9 | min trust | occ recall | occ precision |",
        "|---|---|---|---|---|---|---|",
    ]
    for seed, p in per.items():
        na = p["no_attack"]
        for cfg in (UNSCREENED, "live+trust", SCREENED):
            t = na["trust"].get(cfg)
            g = na["grid"].get(cfg, {})
            tr = f"{t[0]:.3f} | {100 * t[1]:.1f} % | {t[2]:.3f}" if t else "— | — | —"
            rec, pre = g.get("occ_recall"), g.get("occ_precision")
            lines.append(
                f"| {seed} | {cfg} | {tr} | {'—' if rec is None else f'{rec:.3f}'} | "
                f"{'—' if pre is None else f'{pre:.3f}'} |"
            )
    chosen = ", ".join(f"{s}: {p['attackers']}" for s, p in per.items())
    lines.append(f"\nAttackers per seed: {chosen}.\n")
    return "\n".join(lines) + "\n"
