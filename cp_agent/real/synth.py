"""Synthetic real-vehicle traces (record format v1) on a known local track.

    python -m cp_agent.real.synth --out tests/data            # the shipped test traces
    python -m cp_agent.real.synth --now --seconds 30 | cp-agent --station-id 100 --source real \\
        --input stdin --origin 48.2656,11.6707,480       # a live-looking feed, one record per 100 ms
    python -m cp_agent.real.synth --now --udp 127.0.0.1:5600   # the same, one UDP datagram per record

With ``--now`` (or its older name ``--realtime``) the stamps are this host's UTC clock and each
record is written when its stamp is due, as a vehicle's stack does: never ahead of the clock
(a receiver rejects stamps ahead of its clock as ``future_stamp``).

The track: the ego drives counter-clockwise on a circle (default: the roundabout ring,
radius 22 m, 8 m/s); object 1 is a car on the same circle 90° ahead, object 2 a pedestrian
standing still. ``wgs84`` variants carry the same track converted to lat/lon from the
origin with the exact inverse (geo.Origin.to_geodetic), headings as compass degrees.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time
from pathlib import Path

from .geo import Origin

DEFAULT_ORIGIN = Origin(48.2656, 11.6707, 480.0)
T0_NS = 1_797_163_200_000_000_000  # 2026-12-13T12:00:00Z


def iso(ns: int) -> str:
    s, frac = divmod(ns, 10**9)
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(s)) + f".{frac:09d}Z"


def local_track(
    n: int = 30,
    hz: float = 10.0,
    t0_ns: int = T0_NS,
    radius: float = 22.0,
    speed: float = 8.0,
    phase: float = -math.pi / 2,
) -> list[dict]:
    om = speed / radius
    out = []
    for i in range(n):
        t = i / hz
        th = phase + om * t
        yaw = th + math.pi / 2
        th1 = th + math.pi / 2
        out.append(
            {
                "v": 1,
                "stamp": t0_ns + int(round(i * 1e9 / hz)),
                "frame": "local",
                "ego": {
                    "x": radius * math.cos(th),
                    "y": radius * math.sin(th),
                    "yaw": math.atan2(math.sin(yaw), math.cos(yaw)),
                    "speed": speed,
                    "yaw_rate": om,
                    "pos_std": 0.05,
                    "yaw_std": 0.01,
                    "speed_std": 0.1,
                    "length": 4.6,
                    "width": 1.9,
                },
                "objects": [
                    {
                        "id": 1,
                        "x": radius * math.cos(th1),
                        "y": radius * math.sin(th1),
                        "yaw": math.atan2(math.cos(th1), -math.sin(th1)),
                        "vx": -speed * math.sin(th1),
                        "vy": speed * math.cos(th1),
                        "length": 4.5,
                        "width": 1.8,
                        "x_std": 0.2,
                        "y_std": 0.2,
                        "confidence": 0.9,
                        "class": "car",
                    },
                    {
                        "id": 2,
                        "x": 30.0,
                        "y": -30.0,
                        "yaw": 0.0,
                        "length": 0.6,
                        "width": 0.6,
                        "confidence": 0.7,
                        "class": "pedestrian",
                    },
                ],
            }
        )
    return out


def to_wgs84(records: list[dict], origin: Origin = DEFAULT_ORIGIN, iso_stamps: bool = True) -> list[dict]:
    """The same records in frame 'wgs84' (lat/lon, compass headings, ENU velocities)."""
    out = []
    for r in records:
        r = json.loads(json.dumps(r))

        def conv(p: dict) -> None:
            lat, lon, _ = origin.to_geodetic(p.pop("x"), p.pop("y"))
            p["lat"], p["lon"] = float(lat), float(lon)
            if "yaw" in p:
                # compass heading at the point such that the map yaw is preserved exactly
                y = p.pop("yaw")
                best = math.degrees(math.pi / 2 - y)
                d = origin.yaw_from_heading(p["lat"], p["lon"], best) - y
                best += math.degrees(math.atan2(math.sin(d), math.cos(d)))  # meridian convergence
                p["heading_deg"] = best % 360.0
            if "vx" in p:
                # ENU velocity at the point: invert origin.rotate_from (a rotation)
                vx, vy = p.pop("vx"), p.pop("vy")
                ex, ey = origin.rotate_from(p["lat"], p["lon"], 1.0, 0.0)
                c, s = ex, ey  # rotation by angle atan2(ey, ex)
                p["vx"], p["vy"] = c * vx + s * vy, -s * vx + c * vy

        r["frame"] = "wgs84"
        conv(r["ego"])
        for o in r["objects"]:
            conv(o)
        if iso_stamps:
            r["stamp"] = iso(r["stamp"])
        out.append(r)
    return out


def write(path: Path, records: list[dict]) -> None:
    path.write_text("".join(json.dumps(r, separators=(",", ":")) + "\n" for r in records))


def _sink(udp: str | None):
    """Where records go: stdout lines, or one UDP datagram each to HOST:PORT."""
    if udp is None:
        return lambda line: (sys.stdout.write(line + "\n"), sys.stdout.flush())
    host, _, port = udp.rpartition(":")
    if not host or not port.isdigit():
        raise SystemExit(f"--udp {udp!r}: use HOST:PORT, e.g. 127.0.0.1:5600")
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
    return lambda line: sock.sendto(line.encode(), (host, int(port)))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m cp_agent.real.synth", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=None, help="directory: write real_trace*.ndjson there")
    p.add_argument(
        "--now",
        action="store_true",
        help="a live feed: stamps from this host's UTC clock, each record written when its stamp is due "
        "(with --out: files stamped from now, written at once); default: the fixed T0, all at once",
    )
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--hz", type=float, default=10.0)
    p.add_argument("--frame", choices=["local", "wgs84"], default="wgs84")
    p.add_argument("--realtime", action="store_true", help="the same as --now")
    p.add_argument("--udp", default=None, metavar="HOST:PORT", help="send each record as one UDP datagram")
    a = p.parse_args(argv)
    live = a.now or a.realtime
    t0 = time.time_ns() if live else T0_NS
    recs = local_track(int(a.seconds * a.hz), a.hz, t0)
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        write(a.out / "real_trace_local.ndjson", recs)
        write(a.out / "real_trace.ndjson", to_wgs84(recs))
        return 0
    out = recs if a.frame == "local" else to_wgs84(recs, iso_stamps=False)
    send = _sink(a.udp)
    try:
        for r in out:
            if live:
                time.sleep(max(0.0, (r["stamp"] - time.time_ns()) / 1e9))
            send(json.dumps(r, separators=(",", ":")))
    except (BrokenPipeError, KeyboardInterrupt):
        return 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
