"""cp-eval on any map: the region flag, generated maps by name, several scenarios per call.

* ``resolve_region``: ``--region`` / ``--aoi-radius`` -> the evaluated ``Region`` (the shipped
  roundabout keeps its 60 m disc; any other scenario defaults to ``--region auto``), refused
  when its grid would break the memory bound (``sim_bridge.world.region``).
* ``resolve_sumocfg``: ``--sumocfg gen:NAME`` is a generated test map (``sim_bridge.world.mapgen``).
* ``run_many``: ``--sumocfg A --sumocfg B``: one cp-eval per scenario (each in OUT/<name>/), then
  one summary table (OUT/summary.md) of the six-agent, ego and cp3 scores at every scenario.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from cp_schemas.errors import ConfigurationError
from sim_bridge.world.aoi import Region

__all__ = ["resolve_region", "resolve_sumocfg", "run_many", "summary_table"]


def resolve_sumocfg(text: Path | str) -> Path:
    """``gen:NAME``: generated (once, cached) in a child process, so the generator's OpenCV
    threads never live in this one (the evaluation forks its workers)."""
    import subprocess

    s = str(text)
    if not s.startswith("gen:"):
        return Path(s)
    r = subprocess.run([sys.executable, "-m", "sim_bridge.world.mapgen", s[4:]], capture_output=True, text=True)
    if r.returncode != 0:
        raise ConfigurationError(f"--sumocfg {s}: {r.stderr.strip() or 'map generation failed'}")
    return Path(r.stdout.strip().splitlines()[-1])


def resolve_region(args, sumocfg: Path | None, default_region, range_m: float, resolution: float) -> Region | None:
    """The evaluated region, or None (the whole network / log extent, size-checked later)."""
    from sim_bridge.world.aoi import net_file_of
    from sim_bridge.world.region import auto_region, check_region_cells, parse_region
    from sim_bridge.world.sumo_world import parse_connected

    region: Region | None
    if args.aoi_radius is not None:
        cx, cy = args.aoi_centre if args.aoi_centre else (0.0, 0.0)
        region = Region(cx, cy, args.aoi_radius)
    elif args.region is None and default_region is not None:
        region = default_region
    else:
        want = parse_region(args.region or "auto")
        if sumocfg is None:
            region = None if isinstance(want, (str, tuple)) else want
        elif want == "net":
            import sumolib

            x0, y0, x1, y1 = sumolib.net.readNet(str(net_file_of(sumocfg))).getBoundary()
            region = Region((x0 + x1) / 2, (y0 + y1) / 2, None, (x0, y0, x1, y1))
        elif isinstance(want, tuple):
            spec = parse_connected(args.connected)
            region = auto_region(
                sumocfg,
                net_file_of(sumocfg),
                want[1],
                vtype=spec.vtype if spec.kind == "type" else None,
                ids=spec.ids if spec.kind == "ids" else (),
            )
        else:
            region = want
    if region is not None:
        check_region_cells(region.bbox(), resolution, range_m)
    return region


def summary_table(results: dict[str, dict], head: dict[str, str]) -> str:
    """One row per (scenario, configuration) at the lowest noise level; ``head``: metric -> column."""
    from .metrics import METRICS

    lines = [
        "| scenario | configuration | agents | " + " | ".join(head[m] for m in METRICS) + " | status |",
        "|---|---|---:|" + "---:|" * len(METRICS) + "---|",
    ]
    for name, res in results.items():
        if "table" not in res:
            why = res["problems"][0] if res.get("problems") else res.get("error", "failed")
            lines.append(f"| {name} | – | – | " + " | ".join("–" for _ in METRICS) + f" | {why} |")
            continue
        n0 = next(iter(next(iter(res["table"].values()))))
        agents = res.get("agents_per_config", {})
        status = "ok" if not res.get("problems") else res["problems"][0].split(":")[0]
        for cfg, by_noise in res["table"].items():
            cell = by_noise[n0]
            a = agents.get(cfg)
            vals = " | ".join("–" if cell.get(m) is None else f"{cell[m]:.3f}" for m in METRICS)
            lines.append(f"| {name} | {cfg} | {'–' if a is None else f'{a:.1f}'} | {vals} | {status} |")
    return "\n".join(lines) + "\n"


def run_many(argv: list[str], sumocfgs: list[Path], out: Path, eval_main, head: dict[str, str]) -> int:
    """``eval_main`` (cp-eval's main) once per scenario with the same flags, then
    OUT/summary.md (columns named by ``head``); returns the worst exit code."""
    rest, skip = [], False
    for a in argv:  # drop every --sumocfg X and --out X
        if skip:
            skip = False
            continue
        if a in ("--sumocfg", "--out"):
            skip = True
            continue
        if a.startswith(("--sumocfg=", "--out=")):
            continue
        rest.append(a)
    code, results = 0, {}
    for cfg in sumocfgs:
        name = Path(str(cfg)).stem if not str(cfg).startswith("gen:") else str(cfg)[4:]
        sub = out / name
        print(f"cp-eval: == {name} ({cfg}) ==", file=sys.stderr)
        c = eval_main(["--sumocfg", str(cfg), "--out", str(sub), *rest])
        code = max(code, c)
        f = sub / "results.json"
        results[name] = json.loads(f.read_text()) if f.is_file() else {"error": f"exit {c}"}
    out.mkdir(parents=True, exist_ok=True)
    md = "# cp-eval summary\n\nLowest noise level; agents = mean agents fused per scored frame.\n\n" + summary_table(
        results, head
    )
    (out / "summary.md").write_text(md)
    print(md)
    return code
