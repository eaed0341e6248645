"""cp-bench release: the release tables of docs/evaluation.md, from scratch, in one command.

For every scored seed S and noise σ it records the live process chain (``cp-demo --duration D
--seed S --loc-noise σ``: cp-sim → cp-agent processes → a bare ``cp-fusion --static-map truth``
→ cp-record), scores the recording's published grids and its re-fusion (``cp-eval --mcap
run.mcap --score both --configs cp6``), runs the in-process evaluation of the same seeds
(``cp-eval --seed S --noise … --configs ego,cp6 --extensions live[,…]``), and writes the tables
(means over seeds with the spread over seeds; per seed with the per-ego spread) to
``OUT/release.md`` and stdout. Live recordings are timing-sensitive: run it on an idle machine.
``--reuse`` keeps the recordings and results already in ``OUT`` (a re-run only re-tabulates).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from sim_bridge.evaluate.tables import PAPER_TABLE

__all__ = ["main"]

#: (key, label) of every row source, in table order
SOURCES = (
    ("published", "live chain, published grids"),
    ("refused", "live chain, re-fused in-process"),
    ("live", "in-process cp6"),
    ("ego", "in-process ego only"),
    ("baseline", "in-process cp6, the paper's method (baseline)"),
)
COLS = ("fov", "occ_recall", "occ_precision", "occ_recall_xown", "occ_precision_xown")


def _console(name: str) -> str:
    exe = Path(sys.executable).parent / name
    if not exe.exists():
        raise FileNotFoundError(f"{name} not found beside {sys.executable} (is the package installed?)")
    return str(exe)


def _run(argv: list[str], log: Path) -> None:
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as fh:
        rc = subprocess.run(argv, stdout=fh, stderr=subprocess.STDOUT, check=False).returncode
    if rc != 0:
        raise RuntimeError(f"{' '.join(argv[:2])} … failed (exit {rc}); see {log}")


def _live(a: argparse.Namespace, seed: int, noise: float) -> dict:
    """Record one live run (unless reused) and score it both ways; (source -> cell)."""
    d = a.out / "live" / f"s{seed}-n{noise:g}"
    res_file = d / "eval" / "results.json"
    if not (a.reuse and res_file.exists()):
        if not (a.reuse and (d / "run.mcap").exists()):
            demo = [_console("cp-demo"), "--duration", f"{a.duration:g}", "--seed", str(seed)]
            demo += ["--loc-noise", f"{noise:g}", "--out", str(d)]
            _run(demo + ([f"--fusion-args={a.fusion_args}"] if a.fusion_args else []), d / "demo.log")
        ev = [_console("cp-eval"), "--mcap", str(d / "run.mcap"), "--scenario", "roundabout", "--score", "both"]
        _run(ev + ["--configs", "cp6", "--no-plots", "--no-progress", "--out", str(d / "eval")], d / "eval.log")
    r = json.loads(res_file.read_text())
    key = f"{round(noise, 2):g}"
    if "table" not in r.get("published", {}):
        raise RuntimeError(f"{d}: no published grids scored ({r.get('published')})")
    return {"published": r["published"]["table"]["cp6"][key], "refused": r["table"]["cp6"][key]}


def _inprocess(a: argparse.Namespace, seed: int) -> dict:
    """The in-process evaluation of one seed: noise key -> source -> cell."""
    d = a.out / "inproc" / f"s{seed}"
    if not (a.reuse and (d / "results.json").exists()):
        ev = [_console("cp-eval"), "--scenario", "roundabout", "--seed", str(seed), "--noise", a.noise]
        ev += ["--duration", f"{a.duration:g}", "--configs", "ego,cp6", "--extensions", ",".join(a.variants)]
        _run(ev + ["--jobs", str(a.jobs), "--no-plots", "--no-progress", "--out", str(d)], d.with_suffix(".log"))
    v = json.loads((d / "results.json").read_text())["variants"]
    out: dict = {}
    for key in v["live"]["table"]["cp6"]:
        cells = {"live": v["live"]["table"]["cp6"][key], "ego": v["live"]["table"]["ego"][key]}
        cells["baseline"] = v["baseline"]["table"]["cp6"][key]
        cells.update({x: v[x]["table"]["cp6"][key] for x in a.variants if x != "live"})
        out[key] = cells
    return out


def _vs_paper(r: float, p: float, paper: tuple) -> str:
    bits = [
        f"{name} {'ok' if x >= ref - 5e-4 else f'{x - ref:+.3f}'}"
        for name, x, ref in (("R", r, paper[1]), ("P", p, paper[2]))
    ]
    return ", ".join(bits)


def _tables(cells: dict, seeds: list[int], labels: list[tuple[str, str]]) -> str:
    """Markdown: means over seeds (± std over seeds), then per seed (± per-ego std)."""
    head = "| σ | source (mean of seeds " + ", ".join(map(str, seeds)) + ") | FoV | occ. R | occ. P | occ. R excl. own"
    lines = [
        head + " | occ. P excl. own | ± over seeds R / P | paper R / P | vs paper |",
        "|---" * 2 + "|---:" * 5 + "|---|---|---|",
    ]
    per_seed = ["| seed | σ | source | FoV | occ. R | occ. P | occ. R excl. own | occ. P excl. own | per-ego ± R / P |"]
    per_seed.append("|---|---|---|---:|---:|---:|---:|---:|---|")
    for key in sorted({k for s in seeds for k in cells[s]}, key=float):
        paper = PAPER_TABLE["cp6"].get(key)
        for src, label in labels:
            rows = [cells[s][key][src] for s in seeds if src in cells[s].get(key, {})]
            if not rows:
                continue
            m = {c: float(np.mean([r[c] for r in rows])) for c in COLS}
            sd = {c: float(np.std([r[c] for r in rows])) for c in ("occ_recall", "occ_precision")}
            ref = f"{paper[1]:.3f} / {paper[2]:.3f}" if paper else ""
            vs = _vs_paper(m["occ_recall"], m["occ_precision"], paper) if paper and src != "ego" else ""
            vals = " | ".join(f"{m[c]:.3f}" for c in COLS)
            lines.append(
                f"| {key} m | {label} ({len(rows)}) | {vals} | ±{sd['occ_recall']:.3f} / ±{sd['occ_precision']:.3f} | {ref} | {vs} |"
            )
        for s in seeds:
            for src, label in labels:
                r = cells[s].get(key, {}).get(src)
                if r is not None:
                    sp = r["spread"]
                    vals = " | ".join(f"{r[c]:.3f}" for c in COLS)
                    per_seed.append(
                        f"| {s} | {key} m | {label} | {vals} | ±{sp['occ_recall']:.3f} / ±{sp['occ_precision']:.3f} |"
                    )
    return "\n".join(["### Means over the scored seeds", "", *lines, "", "### Per seed", "", *per_seed, ""])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cp-bench release", description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="11,12,13", help="scored seeds (never tune on them)")
    p.add_argument("--noise", default="0,1,2", help="localization sigma list, m")
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run (cp-demo runs real time)")
    p.add_argument("--jobs", type=int, default=2, help="cp-eval worker processes of the in-process runs")
    p.add_argument("--extensions", default="", help="more in-process variants beside live and baseline (cp6 rows)")
    p.add_argument("--fusion-args", default="", help="extra cp-fusion flags for the live runs (default: none)")
    p.add_argument("--no-live", action="store_true", help="the in-process evaluation only (no cp-demo runs)")
    p.add_argument("--no-inprocess", action="store_true", help="the live chain only (no in-process runs)")
    p.add_argument("--reuse", action="store_true", help="keep recordings and results already in OUT")
    p.add_argument("--out", type=Path, default=Path("runs/release"))
    return p


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    noises = [float(x) for x in a.noise.split(",")]
    a.variants = ["live", *[e for e in a.extensions.split(",") if e and e != "live"]]
    t0, cpu0 = time.monotonic(), _cpu()
    cells: dict[int, dict] = {}
    for s in seeds:
        cells[s] = {} if a.no_inprocess else _inprocess(a, s)
        for n in [] if a.no_live else noises:
            print(f"cp-bench release: live chain, seed {s}, σ {n:g} m ...", file=sys.stderr, flush=True)
            cells[s].setdefault(f"{round(n, 2):g}", {}).update(_live(a, s, n))
    labels = [x for x in SOURCES if not (a.no_live and x[0] in ("published", "refused"))]
    labels += [(v, f"in-process cp6, {v}") for v in a.variants if v != "live"]
    if a.no_inprocess:
        labels = labels[:2]
    md = _tables(cells, seeds, labels)
    wall, cpu = time.monotonic() - t0, _cpu() - cpu0
    load = os.getloadavg()
    md += f"\n{wall:.0f} s wall, {cpu:.0f} s CPU (this process and the children it waited for), load average {load[0]:.2f}\n"
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "release.md").write_text(md)
    print(md)
    print(f"cp-bench release: wrote {a.out / 'release.md'}", file=sys.stderr)
    return 0


def _cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime
