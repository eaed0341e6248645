"""cp-bench eval-memory: peak memory and time of cp-eval on a several-km² map vs the roundabout.

    cp-bench eval-memory            # cp-eval --quick on the roundabout and on gen:city (3.4 km²)
    cp-bench eval-memory --quick    # 12 s simulated, noise 0 only
    cp-bench eval-memory --quick --duration 8   # a short check that the command works

Each evaluation runs as its own ``cp-eval`` process (so each peak RSS is its own, read by the
child from ``getrusage`` and written to its results.json), with the same flags. CPU time is
user + system of cp-eval and of its fusion workers (``--jobs 2``: forkserver processes that
report their own CPU time and peak RSS); "with workers" adds the workers' peaks to cp-eval's,
an upper bound of what was resident at once, and is what the memory goal is checked on. The city runs
twice with ``--connected count:6``: like for like with the roundabout (the same 30 m sensor
range and a region of the same size, ``--region auto:120`` against the roundabout's 120 m
disc; this row is checked against the goals), and with cp-eval's defaults for other maps
(``--region auto``, a 200 m square; 50 m range). Printed per run: network area, region, peak
RSS, wall time, time per simulated second, and that time as a ratio to the roundabout's in
the same command. Goals: peak <= 2 GB, ratio <= 2.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["main", "GOAL_RSS_MB", "GOAL_TIME_RATIO"]

from sim_bridge.evaluate.checks import GOAL_RSS_MB

GOAL_TIME_RATIO = 2.0


def _net_area_km2(sumocfg: str) -> float:
    import sumolib

    from sim_bridge.world.aoi import net_file_of

    x0, y0, x1, y1 = sumolib.net.readNet(str(net_file_of(sumocfg))).getBoundary()
    return (x1 - x0) * (y1 - y0) / 1e6


def _one(name: str, flags: list[str], out: Path) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "sim_bridge.evaluate.cli",
        *flags,
        "--out",
        str(out / name),
        "--no-plots",
        "--no-progress",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{name}: cp-eval exit {r.returncode}: {r.stderr.strip().splitlines()[-1:]}")
    res = json.loads((out / name / "results.json").read_text())
    sim_s = float(res["params"]["duration_s"])
    wall = float(res["timing_s"]["total_with_outputs"])
    cpu = float(res["timing_s"]["cpu"])
    ours = cpu - float(res["timing_s"]["cpu_sumo_step"])
    return {
        "cpu_s": cpu,
        "cpu_per_sim_s": cpu / sim_s,
        "ours_per_sim_s": ours / sim_s,
        "name": name,
        "sumocfg": res["params"]["sumocfg"],
        "area_km2": _net_area_km2(res["params"]["sumocfg"]),
        "region": res["params"]["region"],
        "peak_rss_mb": float(res["peak_rss_mb"]),
        "peak_rss_total_mb": float(res["peak_rss_total_mb"]),
        "fused_frames": int(res["fused_frames"]),
        "wall_s": wall,
        "sim_s": sim_s,
        "s_per_sim_s": wall / sim_s,
        "agents": res.get("agents_per_config", {}),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="cp-bench eval-memory", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="12 s simulated, noise 0 only")
    p.add_argument("--duration", type=float, default=None, help="simulated s per run (default 30, --quick 12)")
    p.add_argument("--out", type=Path, default=None, help="keep the cp-eval outputs here")
    args = p.parse_args(argv)
    common: list[str] = ["--quick"] + (["--duration", "12", "--noise", "0"] if args.quick else [])
    common += ["--duration", f"{args.duration:g}"] if args.duration is not None else []
    out = args.out or Path(tempfile.mkdtemp(prefix="cp-bench-evalmem-"))
    city_flags = common + ["--sumocfg", "gen:city", "--connected", "count:6"]
    load0 = os.getloadavg()
    rows = [
        _one("roundabout", common, out),
        _one("city", city_flags + ["--range", "30", "--region", "auto:120"], out),
        _one("city-defaults", city_flags, out),
    ]
    base = rows[0]["cpu_per_sim_s"]
    ours0 = rows[0]["ours_per_sim_s"]
    print(
        "scenario | network km² | region | agents (cp6) | fused frames | peak RSS MB (with workers) | wall s | CPU s "
        "| CPU s per simulated s | time ratio | ratio without SUMO's own step"
    )
    print("---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:")
    for r in rows:
        reg = r["region"]
        rtxt = (
            f"disc r={reg['radius']:g} m"
            if reg["radius"]
            else "{:.0f} x {:.0f} m".format(reg["rect"][2] - reg["rect"][0], reg["rect"][3] - reg["rect"][1])
        )
        print(
            f"{r['name']} | {r['area_km2']:.2f} | {rtxt} | {r['agents'].get('cp6', 0):.1f} | {r['fused_frames']} | "
            f"{r['peak_rss_mb']:.0f} ({r['peak_rss_total_mb']:.0f}) | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | "
            f"{r['cpu_per_sim_s']:.2f} | "
            f"{r['cpu_per_sim_s'] / base:.2f} | {r['ours_per_sim_s'] / ours0:.2f}"
        )
    city = rows[1]
    ok_mem = max(r["peak_rss_total_mb"] for r in rows[1:]) <= GOAL_RSS_MB
    ratio = city["cpu_per_sim_s"] / base
    ok_time = ratio <= GOAL_TIME_RATIO
    load1 = os.getloadavg()
    print("load average (1/5/15 min) at start {:.2f} {:.2f} {:.2f}, at end {:.2f} {:.2f} {:.2f}".format(*load0, *load1))
    print(
        f"goals: peak <= {GOAL_RSS_MB:.0f} MB: {'met' if ok_mem else 'MISSED'}; time <= {GOAL_TIME_RATIO:g}x the "
        f"roundabout per simulated second (city, like for like: {ratio:.2f}x): {'met' if ok_time else 'MISSED'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
