"""Settings of the real-vehicle intake, from cp-agent flags or Python keywords."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

from cp_schemas import models
from cp_schemas.errors import ConfigurationError

from .geo import Origin
from .intake import GateConfig, StampWindow


@dataclass
class RealSettings:
    origin: Origin | None = None
    gate: GateConfig = field(default_factory=GateConfig)
    stall_s: float = 2.0
    max_skew_ms: float = 200.0
    window: StampWindow = field(default_factory=StampWindow)
    tcp_max_clients: int = 16
    tcp_idle_s: float = 30.0
    sensors: list[models.SensorInfo] | None = None


def add_arguments(g: argparse._ArgumentGroup) -> None:
    g.add_argument(
        "--input",
        default=None,
        metavar="PATH",
        help="real: stdin | udp:PORT | tcp:PORT | zenoh (CPMs on cp/<s>/real/<station-id>) | ros2 (see --ros-*) "
        "| rosbag2:PATH (a recorded ROS 2 drive, sqlite3 or MCAP; see --ros-*, --bag-stamps)",
    )
    g.add_argument(
        "--origin",
        default=None,
        metavar="LAT,LON[,ALT]",
        help="real: WGS84 point that is (0, 0) of the local map frame (needed for wgs84 records)",
    )
    g.add_argument("--bind", default="127.0.0.1", help="real: address for udp/tcp inputs (loopback by default)")
    g.add_argument("--stall-s", type=float, default=2.0, help="real: warn when no input came for this long")
    g.add_argument(
        "--max-skew-ms",
        type=float,
        default=200.0,
        help="real: warn when vehicle stamps and the sim clock (cp/<s>/clock) differ by more",
    )
    g.add_argument(
        "--max-future-ms",
        type=float,
        default=500.0,
        help="real: reject records stamped more than this ahead of this host's UTC clock",
    )
    g.add_argument(
        "--max-age-ms",
        type=float,
        default=5000.0,
        help="real: reject records older than this on arrival (0: off, for recorded traces)",
    )
    g.add_argument(
        "--tcp-max-clients",
        type=int,
        default=16,
        help="real: tcp input accepts at most this many clients at once (more are closed)",
    )
    g.add_argument(
        "--tcp-idle-s",
        type=float,
        default=30.0,
        help="real: close a tcp client that sent nothing for this long (0: never)",
    )
    g.add_argument(
        "--gate-m",
        type=float,
        default=10.0,
        help="real: GNSS plausibility gate, metres beyond speed*dt before a fix is rejected",
    )
    g.add_argument("--gate-slack-mps", type=float, default=5.0, help="real: gate growth per second between fixes")
    g.add_argument(
        "--gate-reacquire", type=int, default=5, help="real: consistent fixes at a new place before the gate accepts it"
    )
    g.add_argument("--no-gate", action="store_true", help="real: disable the GNSS plausibility gate")
    g.add_argument(
        "--sensor-fov-deg", type=float, default=360.0, help="real: sensor FoV sent when records carry no 'sensors'"
    )
    g.add_argument("--sensor-range-m", type=float, default=50.0, help="real: sensor range, as above")


def from_args(args: argparse.Namespace) -> RealSettings:
    try:
        origin = Origin.parse(args.origin) if args.origin else None
        sensors = [models.SensorInfo(fov_deg=args.sensor_fov_deg, range_m=args.sensor_range_m)]
        gate = GateConfig(
            gate_m=args.gate_m,
            slack_mps=args.gate_slack_mps,
            reacquire=max(1, args.gate_reacquire),
            enabled=not args.no_gate,
        )
    except ValueError as e:
        raise ConfigurationError(str(e)) from None
    if args.stall_s <= 0 or args.max_skew_ms <= 0:
        raise ConfigurationError("--stall-s and --max-skew-ms must be > 0")
    if args.max_future_ms < 0 or args.max_age_ms < 0:
        raise ConfigurationError("--max-future-ms and --max-age-ms must be >= 0")
    if args.tcp_max_clients < 1 or args.tcp_idle_s < 0:
        raise ConfigurationError("--tcp-max-clients must be >= 1 and --tcp-idle-s >= 0")
    return RealSettings(
        origin=origin,
        gate=gate,
        stall_s=args.stall_s,
        max_skew_ms=args.max_skew_ms,
        window=StampWindow(args.max_future_ms, args.max_age_ms),
        tcp_max_clients=args.tcp_max_clients,
        tcp_idle_s=args.tcp_idle_s,
        sensors=sensors,
    )
