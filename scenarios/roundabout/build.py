#!/usr/bin/env python3
"""Regenerate the shipped roundabout scenario.

Writes the plain SUMO inputs (roundabout.nod.xml, roundabout.edg.xml), the occluders
(roundabout.poly.xml: buildings at the four corners plus the central island), the routes
(roundabout.rou.xml: background flows and the six connected vehicles cv1..cv6) and the
config (roundabout.sumocfg), then builds roundabout.net.xml with the netconvert shipped in
the eclipse-sumo wheel. Everything is deterministic: running it twice gives the same files.

    .venv/bin/python scenarios/roundabout/build.py

Geometry (network metres, ENU, centre of the roundabout at the origin):
  * ring radius R = 22 m, one lane, counter-clockwise (right-hand traffic), 30 km/h;
  * four arms N/E/S/W, 100 m long from the ring, one lane each way, 50 km/h;
  * outer connectors joining neighbouring arm ends via the corners (both directions), so
    connected vehicles can loop: arm in -> ring -> arm out -> connector -> arm in ...;
  * corner buildings (chamfered squares 10..90 m from the axes) that block the view across
    the corners, and a central island (radius 14 m) that blocks the view across the ring.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
NAME = "roundabout"

R = 22.0  # ring radius (lane centre line), m
ARM = 100.0  # arm length beyond the ring, m
OUT = R + ARM  # arm end distance from the centre
ISLAND_R = 14.0  # central island (occluder) radius, m
RING_SPEED = 8.33
ARM_SPEED = 13.89

# arm name -> compass direction angle (math, CCW from +x)
ARMS = {"E": 0.0, "N": 90.0, "W": 180.0, "S": 270.0}
# counter-clockwise order around the ring
CCW = ["E", "N", "W", "S"]


def _fmt(v: float) -> str:
    return f"{v:.2f}"


def _pt(deg: float, r: float) -> tuple[float, float]:
    a = math.radians(deg)
    return (r * math.cos(a), r * math.sin(a))


def _shape(points) -> str:
    return " ".join(f"{_fmt(x)},{_fmt(y)}" for x, y in points)


def ring_edge_id(a: str, b: str) -> str:
    return f"r_{a}{b}"


def nodes_xml() -> str:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<nodes>"]
    for name, deg in ARMS.items():
        x, y = _pt(deg, R)
        lines.append(f'    <node id="r{name}" x="{_fmt(x)}" y="{_fmt(y)}" type="priority"/>')
        x, y = _pt(deg, OUT)
        lines.append(f'    <node id="{name}_o" x="{_fmt(x)}" y="{_fmt(y)}" type="priority"/>')
    for a, b in zip(CCW, CCW[1:] + CCW[:1]):
        # outer corner between neighbouring arm ends (e.g. E_o and N_o -> (OUT, OUT))
        ax, ay = _pt(ARMS[a], OUT)
        bx, by = _pt(ARMS[b], OUT)
        cx, cy = ax + bx, ay + by
        lines.append(f'    <node id="c{a}{b}" x="{_fmt(cx)}" y="{_fmt(cy)}" type="priority"/>')
    lines.append("</nodes>")
    return "\n".join(lines) + "\n"


def edges_xml() -> str:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<edges>"]
    ring_ids = []
    for a, b in zip(CCW, CCW[1:] + CCW[:1]):
        a0 = ARMS[a]
        a1 = ARMS[b] if ARMS[b] > a0 else ARMS[b] + 360.0
        pts = [_pt(a0 + (a1 - a0) * k / 9.0, R) for k in range(10)]
        eid = ring_edge_id(a, b)
        ring_ids.append(eid)
        lines.append(
            f'    <edge id="{eid}" from="r{a}" to="r{b}" numLanes="1" speed="{RING_SPEED}" '
            f'priority="3" shape="{_shape(pts)}"/>'
        )
    for name in ARMS:
        lines.append(
            f'    <edge id="{name}_in" from="{name}_o" to="r{name}" numLanes="1" speed="{ARM_SPEED}" priority="2"/>'
        )
        lines.append(
            f'    <edge id="{name}_out" from="r{name}" to="{name}_o" numLanes="1" speed="{ARM_SPEED}" priority="2"/>'
        )
    for a, b in zip(CCW, CCW[1:] + CCW[:1]):
        # outer connectors via the corner node, both directions
        c = f"c{a}{b}"
        lines.append(f'    <edge id="o_{a}{b}a" from="{a}_o" to="{c}" numLanes="1" speed="{ARM_SPEED}" priority="1"/>')
        lines.append(f'    <edge id="o_{a}{b}b" from="{c}" to="{b}_o" numLanes="1" speed="{ARM_SPEED}" priority="1"/>')
        lines.append(f'    <edge id="o_{b}{a}a" from="{b}_o" to="{c}" numLanes="1" speed="{ARM_SPEED}" priority="1"/>')
        lines.append(f'    <edge id="o_{b}{a}b" from="{c}" to="{a}_o" numLanes="1" speed="{ARM_SPEED}" priority="1"/>')
    nodes = " ".join(f"r{n}" for n in CCW)
    lines.append(f'    <roundabout nodes="{nodes}" edges="{" ".join(ring_ids)}"/>')
    lines.append("</edges>")
    return "\n".join(lines) + "\n"


def ring_path(entry: str, exit_: str, extra_laps: int = 0) -> list[str]:
    """Ring edges from arm `entry` to arm `exit_` (CCW), plus extra full laps."""
    i = CCW.index(entry)
    edges = []
    steps = (CCW.index(exit_) - i) % 4 or 4  # a U-turn is a full lap
    steps += 4 * extra_laps
    for k in range(steps):
        a = CCW[(i + k) % 4]
        b = CCW[(i + k + 1) % 4]
        edges.append(ring_edge_id(a, b))
    return edges


def connector(a: str, b: str) -> list[str]:
    return [f"o_{a}{b}a", f"o_{a}{b}b"]


def buildings() -> list[tuple[str, str, list[tuple[float, float]]]]:
    polys = []
    for qname, sx, sy in (("NE", 1, 1), ("NW", -1, 1), ("SW", -1, -1), ("SE", 1, -1)):
        base = [(10.0, 30.0), (10.0, 90.0), (90.0, 90.0), (90.0, 10.0), (30.0, 10.0)]
        pts = [(sx * x, sy * y) for x, y in base]
        polys.append((f"building_{qname}", "building", pts))
    island = [_pt(k * 360.0 / 24, ISLAND_R) for k in range(24)]
    polys.append(("island", "island", island))
    return polys


def poly_xml() -> str:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<additional>"]
    colors = {"building": "0.6,0.4,0.3", "island": "0.2,0.6,0.2"}
    for pid, ptype, pts in buildings():
        closed = pts + [pts[0]]
        lines.append(
            f'    <poly id="{pid}" type="{ptype}" color="{colors[ptype]}" fill="1" '
            f'layer="-1" shape="{_shape(closed)}"/>'
        )
    lines.append("</additional>")
    return "\n".join(lines) + "\n"


# six connected vehicles: (id, entry arm, exit arm, depart s). Each loops forever:
# entry_in -> ring (one extra lap) -> exit_out -> connector back to the entry arm end.
CONNECTED = [
    ("cv1", "W", "S", 0.0),
    ("cv2", "N", "W", 1.0),
    ("cv3", "E", "N", 2.0),
    ("cv4", "S", "E", 3.0),
    ("cv5", "W", "N", 6.0),
    ("cv6", "E", "S", 8.0),
]


def _neighbours(a: str, b: str) -> bool:
    return abs(CCW.index(a) - CCW.index(b)) in (1, 3)


def cv_loop(entry: str, exit_: str) -> list[str]:
    edges = [f"{entry}_in"] + ring_path(entry, exit_, extra_laps=1) + [f"{exit_}_out"]
    if not _neighbours(entry, exit_):
        raise ValueError("connected loops need neighbouring entry/exit arms")
    return edges + connector(exit_, entry)


def routes_xml() -> str:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>"]
    lines.append(
        '    <vType id="car" vClass="passenger" length="4.5" width="1.8" accel="2.6" '
        'decel="4.5" sigma="0.5" speedDev="0.1" color="0.7,0.7,0.7"/>'
    )
    lines.append(
        '    <vType id="van" vClass="passenger" length="6.0" width="2.1" accel="2.0" '
        'decel="4.5" sigma="0.5" speedDev="0.1" color="0.5,0.5,0.8"/>'
    )
    lines.append(
        '    <vType id="connected" vClass="passenger" length="4.6" width="1.85" accel="2.6" '
        'decel="4.5" sigma="0.3" speedDev="0.05" color="1,0.2,0.2"/>'
    )
    lines.append('    <vTypeDistribution id="background" vTypes="car van" probabilities="0.85 0.15"/>')
    for entry in ARMS:
        for exit_ in ARMS:
            if exit_ == entry:
                continue
            edges = [f"{entry}_in"] + ring_path(entry, exit_) + [f"{exit_}_out"]
            lines.append(f'    <route id="bg_{entry}{exit_}" edges="{" ".join(edges)}"/>')
    for cid, entry, exit_, _ in CONNECTED:
        lines.append(f'    <route id="loop_{cid}" edges="{" ".join(cv_loop(entry, exit_))}" repeat="20"/>')
    # background: ~360 veh/h per arm, split right/straight/left 0.3/0.45/0.25 (Poisson arrivals)
    split = {1: 0.30, 2: 0.45, 3: 0.25}
    for entry in ARMS:
        for exit_ in ARMS:
            if exit_ == entry:
                continue
            k = (CCW.index(exit_) - CCW.index(entry)) % 4
            # a right turn from arm X leaves at the next CCW arm... in right-hand traffic the
            # first exit (k=1) is the right turn
            vph = 360.0 * split[k]
            lines.append(
                f'    <flow id="f_{entry}{exit_}" type="background" route="bg_{entry}{exit_}" '
                f'begin="0" end="3600" period="exp({vph / 3600.0:.5f})" '
                f'departLane="best" departSpeed="max"/>'
            )
    # departures must be sorted: the flows (begin 0) first, then the connected vehicles (0..8 s)
    for cid, _entry, _exit, depart in CONNECTED:
        lines.append(
            f'    <vehicle id="{cid}" type="connected" route="loop_{cid}" depart="{depart:.1f}" '
            f'departLane="best" departSpeed="max"/>'
        )
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


def sumocfg_xml() -> str:
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<configuration>
    <input>
        <net-file value="{NAME}.net.xml"/>
        <route-files value="{NAME}.rou.xml"/>
        <additional-files value="{NAME}.poly.xml"/>
    </input>
    <time>
        <begin value="0"/>
        <end value="3600"/>
        <step-length value="0.1"/>
    </time>
    <processing>
        <collision.action value="warn"/>
        <time-to-teleport value="-1"/>
    </processing>
    <random_number>
        <seed value="42"/>
    </random_number>
    <report>
        <no-step-log value="true"/>
        <verbose value="false"/>
    </report>
</configuration>
"""


def netconvert_binary() -> str:
    import sumolib

    return sumolib.checkBinary("netconvert")


def main() -> int:
    files = {
        f"{NAME}.nod.xml": nodes_xml(),
        f"{NAME}.edg.xml": edges_xml(),
        f"{NAME}.poly.xml": poly_xml(),
        f"{NAME}.rou.xml": routes_xml(),
        f"{NAME}.sumocfg": sumocfg_xml(),
    }
    for fname, text in files.items():
        (HERE / fname).write_text(text)
    cmd = [
        netconvert_binary(),
        "--node-files",
        str(HERE / f"{NAME}.nod.xml"),
        "--edge-files",
        str(HERE / f"{NAME}.edg.xml"),
        "--output-file",
        str(HERE / f"{NAME}.net.xml"),
        "--no-turnarounds.except-deadend",
        "true",
        "--junctions.corner-detail",
        "5",
        "--output.street-names",
        "false",
        "--offset.disable-normalization",
        "true",
        "--no-warnings",
        "true",
    ]
    subprocess.run(cmd, check=True)
    # drop netconvert's absolute paths / timestamps so regeneration is byte-stable
    net = HERE / f"{NAME}.net.xml"
    text = net.read_text()
    start = text.find("<!-- generated on")
    if start >= 0:
        end = text.find("-->", start) + 3
        text = text[:start] + "<!-- generated by scenarios/roundabout/build.py -->" + text[end:]
    net.write_text(text)
    print(f"wrote {', '.join(files)} and {net.name} in {HERE}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
