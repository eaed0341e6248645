"""cp-fusion's command line: the flags, in groups, and the ``ServerConfig`` they make.

The flags' defaults are the ``ServerConfig`` defaults, so the CLI and ``--settings`` files
agree on what an unset option means.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from cp_schemas import cli
from cp_schemas.errors import ConfigurationError
from cp_schemas.geometry import tiles

from .admission import add_admission_arguments
from .config import ServerConfig
from .core.evidence import SoftEvidence
from .core.screening import ScreeningConfig
from .options import EVIDENCE_FLAGS, evidence_from_args


def add_region_arguments(p: argparse.ArgumentParser, d: ServerConfig) -> None:
    """The region the server owns (its grid, or its tile of the map) and its timing."""
    p.add_argument("--region", default=d.region, help="region name (several servers can split an area)")
    p.add_argument(
        "--center",
        default=f"{d.center_x:g},{d.center_y:g}",
        metavar="X,Y",
        help="centre of the region's square grid, map metres",
    )
    p.add_argument("--grid-size", type=int, default=d.grid_size, help="cells per side (N of the N x N grid)")
    p.add_argument(
        "--tile",
        default=None,
        metavar="XMIN,YMIN,XMAX,YMAX",
        help="own this rectangle of the map instead of --center/--grid-size (region sharding)",
    )
    p.add_argument(
        "--overlap-m",
        type=float,
        default=d.overlap_m,
        help="grow the tile's grid by this margin (>= the agents' sensor range: exact seams)",
    )
    p.add_argument(
        "--zone-m",
        type=float,
        default=d.zone_m,
        help="with --tile: subscribe only to the zones (cp-agent --zone-m) near the tile",
    )
    p.add_argument("--resolution", type=float, default=d.resolution, help="cell size, metres")
    p.add_argument("--period-ms", type=float, default=d.period_ms, help="fusion period")
    p.add_argument("--max-age-ms", type=float, default=d.max_age_ms, help="CPMs older than this are stale")


def add_fusion_arguments(p: argparse.ArgumentParser, d: ServerConfig) -> None:
    """The run clock, the static map and the fusion and sensor-model parameters (paper §III)."""
    p.add_argument(
        "--clock",
        choices=["auto", "wall", "sim"],
        default=d.clock,
        help="run clock: the simulator's Clock messages (sim), UTC (wall), or sim when present",
    )
    p.add_argument(
        "--fusion-stamp",
        choices=["now", "sim-step"],
        default=d.fusion_stamp,
        help="each grid's time: now (the run clock) or sim-step (the simulator's latest step while "
        "its clock flows; CPMs are compensated to it; a period without a new step publishes "
        "nothing)",
    )
    p.add_argument(
        "--static-map",
        default=d.static_map,
        metavar="none|truth|FILE",
        help="static occluder map: none, the occluder polygons of the simulator's ground truth, or a "
        "file of polygons in map metres (SUMO .poly.xml or GeoJSON); its hash goes into the config",
    )
    p.add_argument(
        "--tracking",
        choices=["reset", "predict"],
        default=d.tracking,
        help="reset: prior 0.5 every step (the paper); predict: BOF-style motion + decay",
    )
    p.add_argument(
        "--latency-compensation",
        action=argparse.BooleanOptionalAction,
        default=d.latency_compensation,
        help="move objects and poses forward to fusion time by their age",
    )
    p.add_argument("--trust-weighting", action="store_true", help="soften contradicting agents' evidence")
    p.add_argument(
        "--screening",
        action="store_true",
        help="misbehaviour screening: flag agents inconsistent with the others (stamp, position, phantom, "
        "denial, self-contradiction) or with their own past (jump, appear, vanish) and remove a detected liar's "
        "evidence from the grid (trust, second design; not with --trust-weighting)",
    )
    p.add_argument(
        "--screening-hold-max-s",
        type=float,
        default=0.0,
        help="--screening: a station whose own stream broke physics is held out until another agent vouches "
        "for it, or at most this long (0: until vouched for)",
    )
    p.add_argument("--dilation-m", type=float, default=d.dilation_m, help="dilate perceived boxes by this margin")
    p.add_argument("--uncertainty-band", type=float, default=d.uncertainty_band, help="|p-0.5| < band is uncertain")
    p.add_argument(
        "--cov-threshold-m", type=float, default=d.cov_threshold_m, help="localization 1-sigma above this is unreliable"
    )
    p.add_argument("--p-hit", type=float, default=d.p_hit, help="sensor model P(M=1|A=1)")
    p.add_argument("--p-false-alarm", type=float, default=d.p_false_alarm, help="sensor model P(M=1|A=0)")


def add_filter_arguments(p: argparse.ArgumentParser, d: ServerConfig) -> None:
    """Step 1's particle filters: kinematics, particles, process noise, heading proposal."""
    p.add_argument(
        "--motion-model",
        choices=["paper", "centre"],
        default=d.motion_model,
        help="particle filter kinematics: paper (reference point on the axis, lateral term) or "
        "centre (vehicle centre moving along its heading, as SUMO and GNSS/INS report)",
    )
    p.add_argument(
        "--particles",
        type=int,
        default=d.particles,
        help="particles per agent's filter",
    )
    p.add_argument(
        "--pf-process-std",
        type=float,
        default=d.pf_process_std,
        help="particle filter position process noise, m per sqrt(s) (what the motion model misses)",
    )
    p.add_argument(
        "--pf-yaw-proposal",
        choices=["prior", "optimal"],
        default=d.pf_yaw_proposal,
        help="particle headings: prior (the motion's noise alone, the bootstrap filter) or optimal "
        "(drawn given the reported heading: a heading reported far sharper than the process noise "
        "otherwise leaves few particles with weight and the positions stop averaging)",
    )


def add_evidence_arguments(p: argparse.ArgumentParser, d: ServerConfig) -> None:
    """How a CPM becomes evidence on the grid: binary, soft or calibrated."""
    p.add_argument(
        "--evidence",
        choices=["binary", "soft", "calibrated"],
        default=d.evidence.kind,
        help="evidence model: binary (the paper's l_occ/l_free), soft (occupied labels blurred by "
        "the agent's localization sigma), calibrated (measured likelihoods, needs --evidence-table)",
    )
    p.add_argument(
        "--evidence-table",
        type=Path,
        default=None,
        metavar="FILE",
        help="calibrated evidence: the table cp-eval --calibrate wrote (its hash goes into the config)",
    )
    p.add_argument(
        "--soft-sigma-scale",
        type=float,
        default=SoftEvidence().sigma_scale,
        help="soft evidence: multiplies the filter's sigma before blurring",
    )
    p.add_argument(
        "--calibrated-free",
        choices=["pooled", "graded"],
        default="pooled",
        help="calibrated evidence: free labels as one bin (pooled) or graded by distance to claims",
    )
    p.add_argument(
        "--occupied-prior",
        choices=["on", "off"],
        default="on",
        help="calibrated evidence: add the table's measured occupancy prior inside the joint FoV",
    )


def add_localization_arguments(p: argparse.ArgumentParser, d: ServerConfig) -> None:
    """Corrections of the agents' poses from the other agents' views."""
    p.add_argument(
        "--registration",
        action="store_true",
        help="register each agent's view to the others' within its localization uncertainty",
    )
    p.add_argument(
        "--cooperative-localization",
        action="store_true",
        help="fuse each agent's position with the other agents' detections of it",
    )
    p.add_argument(
        "--object-consensus",
        choices=["off", "boxes", "agents"],
        default=d.object_consensus,
        help="boxes: several agents' boxes of one vehicle (mutual nearest, within 2 m) move to their "
        "inverse-variance weighted centre; agents: an agent joined by the others' boxes of it moves there "
        "first",
    )


def add_run_arguments(p: argparse.ArgumentParser, d: ServerConfig) -> None:
    """Seed, wire encoding, duration, settings file, --follow and status logging."""
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument(
        "--grid-encoding",
        choices=["float32", "float32+zstd", "u8", "u8+zstd"],
        default=d.grid_encoding,
        help="fused grid on the wire: float32, or uint8 probability q/254 (|error| <= 1/508); "
        "+zstd compresses it (a mostly unknown 1000x1000 grid is a few kB)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=d.workers,
        metavar="N",
        help="N worker processes compute a share of the agents' fields of view in each step of 8 or "
        "more agents, on other cores (0: all in this process; the grids are the same either way; "
        "cp-bench fusion --workers 0 N measures the gain)",
    )
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: run on)")
    p.add_argument(
        "--settings",
        type=Path,
        default=None,
        help="JSON file of ServerConfig fields (flags given explicitly still apply on top)",
    )
    p.add_argument(
        "--follow",
        default=None,
        metavar="REGION",
        help="instead of a timer, step on REGION's grids as they arrive (from cp-replay of a "
        "log): each step redone with exactly the CPMs it names; publish under --region",
    )
    p.add_argument("--status-every", type=float, default=5.0)


def build_parser() -> argparse.ArgumentParser:
    p = cli.parser(
        "cp-fusion",
        "Fuse the agents' CPMs into a probabilistic occupancy grid (paper §III) "
        "and publish the grid, the uncertainty map and the reliability report.",
    )
    d = ServerConfig()
    add_region_arguments(p, d)
    add_admission_arguments(p, d)
    add_fusion_arguments(p, d)
    add_filter_arguments(p, d)
    add_evidence_arguments(p, d)
    add_localization_arguments(p, d)
    add_run_arguments(p, d)
    return p


def config_from_args(args: argparse.Namespace, argv: list[str] | None) -> ServerConfig:
    """The flags as a ``ServerConfig``; with ``--settings``, the file's fields apply unless a flag
    is given explicitly in ``argv`` (any evidence flag replaces the file's whole evidence model)."""
    base = {}
    if args.settings is not None:
        base = json.loads(Path(args.settings).read_text())
    try:
        cx, cy = (float(v) for v in args.center.split(","))
    except ValueError:
        raise ConfigurationError(f"--center must be X,Y, got {args.center!r}") from None
    tile = tiles.parse_tile(args.tile) if args.tile else None
    if args.screening and args.trust_weighting:
        raise ConfigurationError("--screening and --trust-weighting are two trust designs: choose one")
    flags = dict(
        scenario=args.scenario,
        region=args.region,
        center_x=cx,
        center_y=cy,
        grid_size=args.grid_size,
        tile=tile,
        overlap_m=args.overlap_m,
        zone_m=args.zone_m,
        resolution=args.resolution,
        period_ms=args.period_ms,
        max_age_ms=args.max_age_ms,
        max_future_ms=args.max_future_ms,
        admit=args.admit,
        max_stations=args.max_stations,
        evict_after_s=args.evict_after_s,
        clock=args.clock,
        fusion_stamp=args.fusion_stamp,
        static_map=args.static_map,
        tracking=args.tracking,
        latency_compensation=args.latency_compensation,
        trust_weighting=args.trust_weighting,
        screening=ScreeningConfig(hold_max_s=args.screening_hold_max_s) if args.screening else None,
        dilation_m=args.dilation_m,
        uncertainty_band=args.uncertainty_band,
        cov_threshold_m=args.cov_threshold_m,
        p_hit=args.p_hit,
        p_false_alarm=args.p_false_alarm,
        motion_model=args.motion_model,
        particles=args.particles,
        pf_process_std=args.pf_process_std,
        pf_yaw_proposal=args.pf_yaw_proposal,
        evidence=evidence_from_args(args),
        registration=args.registration,
        cooperative_localization=args.cooperative_localization,
        object_consensus=args.object_consensus,
        seed=args.seed,
        grid_encoding=args.grid_encoding,
        workers=args.workers,
        duration_s=args.duration,
        follow=args.follow,
    )
    if flags["static_map"] not in ("none", "truth"):
        from .static_maps import file_sha256

        try:
            flags["static_map_sha256"] = file_sha256(flags["static_map"])
        except OSError as err:
            raise ValueError(f"--static-map {flags['static_map']}: {err.strerror}") from None
    if base:
        given = {a.lstrip("-").split("=")[0].replace("-", "_") for a in (argv or []) if a.startswith("--")}
        if given & EVIDENCE_FLAGS:
            given.add("evidence")
        flags = {**base, **{k: v for k, v in flags.items() if k in given or k not in base}}
    return ServerConfig(**flags)
