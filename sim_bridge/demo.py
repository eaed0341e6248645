"""cp-demo: a full local Collective Perception run on the shipped roundabout or any scenario.

    cp-demo                                  # the roundabout, its six connected vehicles
    cp-demo --sumocfg gen:city --agents 6    # a generated 3.4 km² map: count:6 in --region auto
    cp-demo --sumocfg my/x.sumocfg --region 100,100,300,300

Starts an embedded Zenoh router (in this process), cp-sim (SUMO in real time), one
cp-agent process per connected vehicle, cp-fusion and cp-record, shows progress, then
prints a summary (agents seen, messages, rejected, FoV coverage, occupied recall and
precision against ground truth) and writes a picture: ground truth | fused grid |
uncertainty map. Everything the run put on the bus is in the MCAP log beside it.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cp_schemas import cli, grids, keys, models
from cp_schemas.bus import Bus, BusConfig
from cp_schemas.errors import Unavailable

from . import demo_report
from .demo_report import Tally

if TYPE_CHECKING:
    from sim_bridge.world.aoi import Region


def _bin(name: str) -> str:
    path = Path(sys.executable).parent / name
    if not path.exists():
        raise Unavailable(f"{path} not found; run ./cp-hybrid setup")
    return str(path)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def build_parser() -> argparse.ArgumentParser:
    p = cli.parser(
        "cp-demo",
        "Run the whole cp-hybrid stack locally on the roundabout and summarise it.",
        bus_mode=None,
        scenario=False,
    )
    p.add_argument(
        "--scenario",
        default=None,
        help="the key space cp/<scenario>/... of every process the demo starts (default: roundabout, "
        "or the --sumocfg file's name)",
    )
    p.add_argument("--duration", type=float, default=40.0, help="simulated seconds (real time)")
    p.add_argument("--agents", type=int, default=6, help="connected agents (one cp-agent process each)")
    p.add_argument(
        "--out", type=Path, default=None, help="output folder (default ./runs/demo-<time> under the current directory)"
    )
    p.add_argument("--seed", type=int, default=42)
    p.add_argument("--loc-noise", type=float, default=0.5, help="agents' localization noise sigma, metres")
    p.add_argument(
        "--sensor-range",
        type=float,
        default=30.0,
        help="virtual sensor range, metres (30: the evaluation protocol, docs/evaluation.md)",
    )
    p.add_argument("--rate-hz", type=float, default=10.0)
    p.add_argument("--delay-ms", type=float, default=20.0)
    p.add_argument("--jitter-ms", type=float, default=5.0)
    p.add_argument("--loss", type=float, default=0.01)
    p.add_argument(
        "--fusion-args",
        default="",
        metavar="'FLAGS'",
        help="extra cp-fusion flags, e.g. '--no-fusion.latency-compensation --fusion.evidence.kind binary' "
        "(default: none, cp-fusion's defaults, the evaluated configuration)",
    )
    p.add_argument("--preset", default=None, metavar="NAME|FILE", help="cp-fusion --preset (e.g. paper)")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="cp-fusion's configuration tree (TOML or JSON); the demo's --grid-size, --resolution, --seed and "
        "--grid-encoding apply on top",
    )
    p.add_argument(
        "--set", dest="settings", action="append", default=[], metavar="PATH=VALUE", help="cp-fusion --set (repeatable)"
    )
    p.add_argument("--grid-size", type=int, default=400)
    p.add_argument(
        "--grid-encoding",
        choices=["float32", "float32+zstd", "u8", "u8+zstd"],
        default="u8+zstd",
        help="the fused grid's wire encoding (cp-fusion --output.grid-encoding)",
    )
    p.add_argument("--resolution", type=float, default=0.5)
    p.add_argument(
        "--listen",
        default=None,
        metavar="ENDPOINT",
        help="embedded router endpoint (default: a free tcp/127.0.0.1 port)",
    )
    p.add_argument("--no-record", action="store_true", help="skip the MCAP recorder")
    p.add_argument(
        "--sumocfg",
        default=None,
        metavar="PATH|gen:NAME",
        help="any SUMO scenario instead of the roundabout (gen:NAME: a generated test map); its "
        "--agents connected vehicles are kept inside --region (count:N), SUMO settles 60 s first",
    )
    p.add_argument(
        "--region",
        default="auto",
        metavar="auto|X0,Y0,X1,Y1",
        help="with --sumocfg: the region scored and fused (auto: where the routes are densest, one fusion grid wide)",
    )
    return p


@dataclass
class Scene:
    """What the demo runs: the scenario, its fused and scored region, cp-sim's extra flags."""

    name: str  # the map, as the summary names it
    scenario: str  # the key space cp/<scenario>/... of every process
    net: Path
    region: Region
    sim_flags: list[str]
    settle_s: float = 0.0  # cp-sim steps this long before the run (stamps include it)


def scene_of(args: argparse.Namespace) -> Scene:
    from sim_bridge.world.aoi import Region, net_file_of
    from sim_bridge.world.sumo_world import SCENARIOS, scenario_sumocfg

    if args.sumocfg is None:
        flags = ["--connected", "type:connected" if args.agents == 6 else f"count:{args.agents}"]
        scenario = args.scenario or "roundabout"
        if scenario != "roundabout":  # cp-sim finds a shipped scenario by its key space name otherwise
            flags += ["--sumocfg", str(scenario_sumocfg("roundabout"))]
        net = SCENARIOS / "roundabout" / "roundabout.net.xml"
        return Scene("roundabout", scenario, net, Region(0.0, 0.0, 60.0), flags)
    from sim_bridge.evaluate.maps import resolve_sumocfg
    from sim_bridge.world.region import auto_region, parse_region

    cfg = resolve_sumocfg(args.sumocfg).resolve()
    side = args.grid_size * args.resolution * 0.8
    want = parse_region(args.region)
    region = auto_region(cfg, net_file_of(cfg), side) if isinstance(want, tuple) or want == "net" else want
    x0, y0, x1, y1 = region.bbox()
    flags = [
        "--sumocfg",
        str(cfg),
        "--connected",
        f"count:{args.agents}",
        "--settle",
        "60",
        "--region",
        f"{x0:g},{y0:g},{x1:g},{y1:g}" if region.radius is None else f"{region.cx:g},{region.cy:g},{region.radius:g}",
    ]
    return Scene(cfg.stem, args.scenario or cfg.stem, net_file_of(cfg), region, flags, settle_s=60.0)


class Demo:
    def __init__(self, args: argparse.Namespace, log) -> None:
        self.args = args
        self.log = log
        self.out: Path = args.out or Path.cwd() / "runs" / time.strftime("demo-%Y%m%d-%H%M%S")
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "logs").mkdir(exist_ok=True)
        self.endpoint = args.listen or f"tcp/127.0.0.1:{_free_port()}"
        self.procs: dict[str, subprocess.Popen] = {}
        self.tally = Tally()
        self.truth: collections.deque[models.GroundTruth] = collections.deque(maxlen=100)
        self._aoi_cache: dict[tuple, np.ndarray] = {}
        self.unc_by_seq: dict[int, models.UncertaintyMap] = {}
        self.t0_ns: int | None = None  # the run clock at simulation step 0
        self.step_ns = 100_000_000  # the shipped scenario's step; updated from the Clock
        self.scene = scene_of(args)

    def start(self, name: str, *cmd: str) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with open(self.out / "logs" / f"{name}.log", "wb") as log:  # the child keeps its own descriptor
            self.procs[name] = subprocess.Popen(
                [*cmd, "--connect", self.endpoint, "--mode", "client"], stdout=log, stderr=subprocess.STDOUT, env=env
            )

    def sim_seconds(self, t_ns: int) -> float:
        """Simulated seconds since the start of the run (stamps may be UTC or sim time)."""
        if self.t0_ns is None:
            return 0.0
        return (t_ns - self.t0_ns) / 1e9

    # -- metrics -----------------------------------------------------------------
    def _aoi(self, spec) -> np.ndarray:
        from sim_bridge.world.aoi import region_mask, road_surface

        k = (spec.origin_x, spec.origin_y, spec.resolution, spec.width, spec.height)
        if k not in self._aoi_cache:
            self._aoi_cache[k] = road_surface(self.scene.net, spec) & region_mask(spec, self.scene.region)
        return self._aoi_cache[k]

    def score(self, g: models.FusedGrid) -> None:
        from cp_schemas.grids import spec_of_grid
        from sim_bridge.evaluate.metrics import frame_metrics
        from sim_bridge.world.truth import truth_grid, vehicles_from_truth

        if not self.truth:
            return
        t = g.header.generation_time_ns
        gt = min(self.truth, key=lambda m: abs(m.time_ns - t))
        if abs(gt.time_ns - t) > 200_000_000:
            return
        prob = grids.array_from_grid(g.grid, "occupancy")
        spec = spec_of_grid(g.grid)
        truth = truth_grid(vehicles_from_truth(gt), spec).astype(bool)
        m = frame_metrics(prob, truth, prob != 0.5, self._aoi(spec))
        m["t_s"] = self.sim_seconds(t)
        self.tally.frames.append(m)
        # the picture and the report show this moment (the final grids, after the agents
        # have stopped, are empty by design: stale agents leave the prior)
        self.tally.shown = (g, gt, self.unc_by_seq.get(g.header.seq), self.tally.last_rel)

    # -- bus intake ---------------------------------------------------------------
    def intake(self, inboxes: dict) -> None:
        for r in inboxes["cpm"].drain():
            if r.msg is None:
                self.tally.rejected[r.rejected.label] += 1
                continue
            sid = r.msg.header.station_id
            self.tally.cpm[sid] += 1
            self.tally.agents_seen.add(sid)
        for r in inboxes["clock"].drain():
            if r.msg is not None:
                self.step_ns = int(round(r.msg.step_length_s * 1e9))
        for r in inboxes["truth"].drain():
            if r.msg is not None:
                self.truth.append(r.msg)
                if self.t0_ns is None and r.msg.step > 0:
                    # step k is stamped k step-lengths after step 0; the clock gives the length
                    settle = int(round(self.scene.settle_s * 1e9 / self.step_ns))
                    self.t0_ns = r.msg.time_ns - (r.msg.step - settle) * self.step_ns
        for r in inboxes["unc"].drain():
            if r.msg is not None:
                self.unc_by_seq[r.msg.header.seq] = r.msg
                while len(self.unc_by_seq) > 50:
                    del self.unc_by_seq[next(iter(self.unc_by_seq))]
        for r in inboxes["rel"].drain():
            if r.msg is not None:
                self.tally.last_rel = r.msg
        for r in inboxes["grid"].drain():
            if r.msg is None:
                continue
            self.tally.grids += 1
            if self.tally.grids % 5 == 0:  # score every 0.5 s: plenty for a summary
                self.score(r.msg)

    def progress(self, t_sim: float, final: bool = False) -> None:
        a = self.args
        frac = min(1.0, t_sim / a.duration) if a.duration else 0.0
        bar = "#" * int(frac * 30) + "." * (30 - int(frac * 30))
        f = self.tally.frames[-1] if self.tally.frames else {}
        line = (
            f"[{bar}] {t_sim:5.1f}/{a.duration:.0f} s | agents {len(self.tally.agents_seen)} | "
            f"CPMs {sum(self.tally.cpm.values())} | grids {self.tally.grids} | "
            f"FoV {f.get('fov', float('nan')):.2f} occ.recall {f.get('occ_recall', float('nan')):.2f}"
        )
        if sys.stderr.isatty():
            print("\r" + line, end="\n" if final else "", file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)

    def run(self) -> int:
        self.log.info("output folder %s; embedded router on %s", self.out, self.endpoint)
        with Bus(BusConfig(mode="router", listen=[self.endpoint])) as bus:
            inboxes = self._subscribe(bus)
            watch = bus.watch_alive(self.scene.scenario)
            self._start_processes()
            failed, sim_t = self._follow(inboxes)
            time.sleep(0.5)
            self.intake(inboxes)
            self.progress(sim_t, final=True)
            alive_at_end = sorted(watch.alive_idents("agent"))
            self.stop_all()
        return self._report(alive_at_end, failed)

    def _subscribe(self, bus: Bus) -> dict:
        s = self.scene.scenario
        return {
            "cpm": bus.subscribe(keys.all_of(s, "cpm"), maxsize=100000),
            "truth": bus.subscribe(keys.truth(s), maxsize=1000),
            "clock": bus.subscribe(keys.clock(s), maxsize=1000),
            "grid": bus.subscribe(keys.grid(s, "main"), maxsize=1000),
            "unc": bus.subscribe(keys.uncertainty(s, "main"), maxsize=1000),
            "rel": bus.subscribe(keys.reliability(s, "main"), maxsize=1000),
        }

    def _start_processes(self) -> None:
        """cp-record, cp-fusion, one cp-agent per station, then cp-sim, which waits for the agents."""
        a = self.args
        s = self.scene.scenario
        cx, cy = self.scene.region.cx, self.scene.region.cy
        if not a.no_record:
            self.start("record", _bin("cp-record"), "--scenario", s, "--out", str(self.out / "run.mcap"))
        self.start(
            "fusion",
            _bin("cp-fusion"),
            "--scenario",
            s,
            *(["--preset", a.preset] if a.preset else []),
            *(["--config", str(a.config)] if a.config else []),
            *[f"--set={item}" for item in a.settings],
            "--region.static-map",
            "truth",
            f"--region.center={cx:g},{cy:g}",
            "--region.grid-size",
            str(a.grid_size),
            "--region.resolution",
            str(a.resolution),
            "--fusion.seed",
            str(a.seed),
            "--output.grid-encoding",
            a.grid_encoding,
            *shlex.split(a.fusion_args),
        )
        for sid in range(1, a.agents + 1):
            self.start(
                f"agent{sid}",
                _bin("cp-agent"),
                "--scenario",
                s,
                "--station-id",
                str(sid),
                "--source",
                "sim",
                "--rate-hz",
                str(a.rate_hz),
                "--delay-ms",
                str(a.delay_ms),
                "--jitter-ms",
                str(a.jitter_ms),
                "--loss",
                str(a.loss),
                "--seed",
                str(a.seed + sid),
            )
        # the simulator waits until every agent process is alive, then starts the clock
        self.start(
            "sim",
            _bin("cp-sim"),
            "--scenario",
            s,
            "--pace",
            "realtime",
            "--duration",
            str(a.duration),
            "--seed",
            str(a.seed),
            "--loc-noise",
            str(a.loc_noise),
            "--range",
            str(a.sensor_range),
            *self.scene.sim_flags,
            "--wait-agents",
            str(a.agents),
            "--truth-grid",
            f"{cx:g},{cy:g},{a.grid_size},{a.resolution}",
            "--wait-timeout",
            "60",
        )

    def _follow(self, inboxes: dict) -> tuple[str | None, float]:
        """Take in the bus and show progress until cp-sim ends; (why it failed or None, sim seconds)."""
        a = self.args
        t_wall0 = time.monotonic()
        last = 0.0
        sim_t = 0.0
        failed = None
        while True:
            time.sleep(0.1)
            self.intake(inboxes)
            if self.truth:
                sim_t = self.sim_seconds(self.truth[-1].time_ns)
            if time.monotonic() - last >= 1.0:
                last = time.monotonic()
                self.progress(sim_t)
            dead = [n for n, p in self.procs.items() if p.poll() not in (None, 0) or (n != "sim" and p.poll() == 0)]
            if dead:
                failed = f"process(es) {', '.join(dead)} exited early; see {self.out / 'logs'}"
                break
            if self.procs["sim"].poll() == 0:
                break
            if time.monotonic() - t_wall0 > a.duration + 120:
                failed = "the simulation did not finish in time"
                break
        return failed, sim_t

    def _report(self, alive_at_end: list[str], failed: str | None) -> int:
        """summary.json, the printed summary and the picture; 1 when the run failed or is incomplete."""
        a = self.args
        log = self.log
        summary = {"scenario": self.scene.scenario} | demo_report.summary(self.tally, self.out, a, alive_at_end, failed)
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2))
        demo_report.print_summary(summary, self.scene.name)
        if self.tally.shown is not None:
            png = demo_report.picture(
                self.tally, self.out, self.sim_seconds(self.tally.shown[0].header.generation_time_ns)
            )
            print(f"picture:  {png}")
        if failed:
            log.error("%s", failed)
            return 1
        if not summary["grids"] or summary["agents_seen"] < a.agents:
            log.error("incomplete run: %d grids, %d/%d agents seen", summary["grids"], summary["agents_seen"], a.agents)
            return 1
        return 0

    def stop_all(self) -> None:
        order = ["sim"] + [n for n in self.procs if n.startswith("agent")] + ["fusion", "record"]
        for n in order:
            p = self.procs.get(n)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in self.procs.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()


@cli.entry_point("cp-demo")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = cli.setup_logging(args.log_level, "cp-demo")
    if args.agents < 1:
        cli.fail(log, "--agents must be at least 1")
    demo = Demo(args, log)
    try:
        return demo.run()
    except KeyboardInterrupt:
        demo.stop_all()
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
