"""cp-sim's command line: its argument groups and the sensor config they build.

The groups are plain functions on one parser so ``cp-sim --help`` lists the run, what is
published, agent sync, stamps, the world, output, then the virtual sensors and the bus, in
that order; the sensor flags and ``--station-*`` overrides become validated ``SensorConfig``s
before the run starts (a bad value fails at once, not mid-run).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .world.sensors import SensorConfig


def _kv_float(s: str) -> tuple[int, float]:
    k, _, v = s.partition("=")
    if not k.isdigit() or not v:
        raise argparse.ArgumentTypeError(f"expected STATION=VALUE, got {s!r}")
    return int(k), float(v)


def _kv_json(s: str) -> tuple[int, dict]:
    k, _, v = s.partition("=")
    if not k.isdigit() or not v:
        raise argparse.ArgumentTypeError(f"expected STATION=JSON, got {s!r}")
    text = v if v.lstrip().startswith("{") else Path(v).read_text()
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"station {k}: bad JSON: {e}") from None
    if not isinstance(d, dict):
        raise argparse.ArgumentTypeError(f"station {k}: expected a JSON object")
    return int(k), d


def station_configs(base: SensorConfig, args: argparse.Namespace) -> dict[int, SensorConfig]:
    """Per-station overrides of the common sensor config (validated now, not mid-run)."""
    out: dict[int, dict] = {}
    for sid, sigma in args.station_loc_noise:
        out.setdefault(sid, {})["loc_std"] = sigma
    for sid, d in args.station_config:
        out.setdefault(sid, {}).update(d)
    return {sid: SensorConfig(**{**base.model_dump(), **d}) for sid, d in out.items()}


def add_sensor_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("virtual sensors (all connected vehicles)")
    g.add_argument(
        "--sensor-config",
        type=Path,
        default=None,
        metavar="JSON",
        help="SensorConfig as JSON (flags below override its fields)",
    )
    g.add_argument("--fov", type=float, default=None, help="FoV angle in degrees (default 360)")
    g.add_argument("--range", dest="range_m", type=float, default=None, help="sensor range m (default 50)")
    g.add_argument("--mount-x", type=float, default=None)
    g.add_argument("--mount-yaw", type=float, default=None, help="sensor boresight vs heading, rad")
    g.add_argument("--p-detect", type=float, default=None, help="detection probability (default 0.95)")
    g.add_argument(
        "--min-visible", type=float, default=None, help="share of centre+corners that must be seen (default 0.4)"
    )
    g.add_argument("--pos-noise", type=float, default=None, help="object position sigma m (default 0.2)")
    g.add_argument("--vel-noise", type=float, default=None, help="object velocity sigma m/s (default 0.3)")
    g.add_argument("--yaw-noise", type=float, default=None, help="object yaw sigma rad (default 0.05)")
    g.add_argument("--fp-rate", type=float, default=None, help="false positives per view (Poisson mean)")
    g.add_argument(
        "--loc-noise",
        type=float,
        default=None,
        metavar="SIGMA",
        help="ego localization sigma m (paper: 0, 0.5, 1, 1.5, 2)",
    )
    g.add_argument("--loc-bias", type=str, default=None, metavar="BX,BY", help="ego position bias m")
    g.add_argument("--loc-yaw-noise", type=float, default=None, help="ego yaw sigma rad")
    g.add_argument(
        "--loc-tau",
        type=float,
        default=None,
        metavar="S",
        help="ego position error correlation time s (0: white per step)",
    )
    g.add_argument(
        "--station-loc-noise",
        type=_kv_float,
        action="append",
        default=[],
        metavar="N=SIGMA",
        help="per-station localization sigma (repeatable)",
    )
    g.add_argument(
        "--station-config",
        type=_kv_json,
        action="append",
        default=[],
        metavar="N=JSON",
        help="per-station SensorConfig fields, inline JSON or a file, e.g. "
        '3=\'{"fov_deg": 120, "loc_std": 2}\' (repeatable)',
    )
    g.add_argument("--no-vehicle-occlusion", action="store_true")
    g.add_argument("--no-static-occlusion", action="store_true")


def sensor_config_from_args(args: argparse.Namespace) -> SensorConfig:
    base = {}
    if args.sensor_config is not None:
        base = json.loads(Path(args.sensor_config).read_text())
    m = {
        "fov": "fov_deg",
        "range_m": "range_m",
        "mount_x": "mount_x",
        "mount_yaw": "mount_yaw",
        "p_detect": "p_detect",
        "min_visible": "min_visible_fraction",
        "pos_noise": "pos_std",
        "vel_noise": "vel_std",
        "yaw_noise": "yaw_std",
        "fp_rate": "fp_rate",
        "loc_noise": "loc_std",
        "loc_yaw_noise": "loc_yaw_std",
        "loc_tau": "loc_tau_s",
    }
    for a, f in m.items():
        v = getattr(args, a)
        if v is not None:
            base[f] = v
    if args.loc_bias:
        bx, by = (float(x) for x in args.loc_bias.split(","))
        base["loc_bias_x"], base["loc_bias_y"] = bx, by
    if args.no_vehicle_occlusion:
        base["vehicle_occlusion"] = False
    if args.no_static_occlusion:
        base["static_occlusion"] = False
    return SensorConfig(**base)


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """What to simulate and how fast: scenario, vehicles, seed, duration, pacing."""
    p.add_argument(
        "--scenario", default="roundabout", help="key space name; also the shipped scenario unless --sumocfg is given"
    )
    p.add_argument("--sumocfg", type=Path, default=None, help="any SUMO config to run instead")
    p.add_argument(
        "--connected", default="type:connected", help="ids:a,b | type:NAME | count:N | none (default type:connected)"
    )
    p.add_argument("--seed", type=int, default=42)
    p.add_argument("--duration", type=float, default=120.0, help="simulated seconds (0: until SUMO ends)")
    p.add_argument("--step-length", type=float, default=0.1)
    p.add_argument("--pace", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--rt-factor", type=float, default=1.0, help="realtime: simulated s per wall s")
    p.add_argument(
        "--step-delay-ms", type=float, default=0.0, help="lockstep: pause after each step so slower consumers keep up"
    )


def add_publish_arguments(p: argparse.ArgumentParser) -> None:
    """How often views, truth and the ground-truth grid are published."""
    p.add_argument("--view-every", type=int, default=1, help="publish views every N steps")
    p.add_argument("--truth-every", type=int, default=1, help="publish ground truth every N steps")
    p.add_argument(
        "--truth-grid-every",
        type=int,
        default=1,
        help="publish the ground-truth occupancy grid every N steps (0: never)",
    )
    p.add_argument(
        "--truth-grid",
        default="0,0,400,0.5",
        metavar="CX,CY,N,RES",
        help="ground-truth grid: centre, cells per side, cell size (m)",
    )


def add_agent_sync_arguments(p: argparse.ArgumentParser) -> None:
    """Waiting for cp-agent processes before the run and, with --sync-agents, each step."""
    p.add_argument(
        "--wait-agents", type=int, default=0, help="before stepping, wait until this many cp-agent processes are alive"
    )
    p.add_argument("--wait-timeout", type=float, default=30.0)
    p.add_argument(
        "--sync-agents",
        action="store_true",
        help="lockstep barrier: after each view step, wait until every live cp-agent that got a "
        "view has published a CPM generated within --sync-period-ms of this step's time",
    )
    p.add_argument(
        "--sync-period-ms",
        type=float,
        default=100.0,
        help="the agents' CPM period in simulated ms (default 100: 10 Hz)",
    )
    p.add_argument(
        "--sync-timeout-ms",
        type=float,
        default=500.0,
        help="give up waiting for a silent agent after this long (wall ms)",
    )


def add_stamp_arguments(p: argparse.ArgumentParser) -> None:
    """Which clock stamps the messages, and vehicle-in-the-loop (hybrid) mode."""
    p.add_argument(
        "--stamps",
        choices=["auto", "utc", "sim"],
        default="auto",
        help="clock of all stamps: UTC, or simulation time from 0; auto: UTC when pacing "
        "real time x1 (so ages are measurable against wall clocks), else sim",
    )
    p.add_argument(
        "--hybrid",
        action="store_true",
        help="vehicle-in-the-loop: mirror real vehicles (source=REAL CPMs on cp/<s>/cpm/*) into SUMO "
        "and stamp clock, truth and views in UTC (use with --pace realtime)",
    )
    p.add_argument(
        "--real-timeout",
        type=float,
        default=2.0,
        help="hybrid: remove a real vehicle's mirror after this many s without a CPM",
    )


def add_world_arguments(p: argparse.ArgumentParser) -> None:
    """The part of the world that counts: region, settling, occluders, the WGS84 origin."""
    p.add_argument(
        "--region",
        default=None,
        metavar="X0,Y0,X1,Y1|CX,CY,R|auto[:SIDE]",
        help="count:N keeps N connected vehicles inside this region (default: the whole network); "
        "a vehicle that leaves hands its station id to one inside",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=0.0,
        metavar="S",
        help="run SUMO this many simulated seconds (as fast as possible, nothing published) "
        "before the run: imported and generated scenarios start empty",
    )
    p.add_argument(
        "--occluder-map",
        default=None,
        metavar="default|all|FILE",
        help="which polygon types block sight: the built-in map (buildings, walls; not land use, "
        "vegetation, water, parking, lines), all filled polygons, or a rules file "
        "(docs/evaluation.md, 'Occluders')",
    )
    p.add_argument(
        "--occluder-types",
        default=None,
        help="comma list of SUMO polygon types that block sight (replaces --occluder-map)",
    )
    p.add_argument(
        "--origin",
        default=None,
        metavar="LAT,LON[,ALT]",
        help="WGS84 point of the map frame's (0, 0), published retained on cp/<s>/map "
        "(default: origin.json beside the .sumocfg; none: no map frame, with a warning)",
    )


def add_output_arguments(p: argparse.ArgumentParser) -> None:
    """Progress lines, quiet mode and the run summary file."""
    p.add_argument("--progress-every", type=float, default=5.0, help="progress line every N wall s")
    p.add_argument("--quiet", action="store_true")
    p.add_argument(
        "--summary-json",
        type=Path,
        default=None,
        metavar="FILE",
        help="write a run summary (steps, rates, messages, stations) as JSON at the end",
    )
