"""The virtual agents of ``cp-bench e2e``: one publisher process, ``n`` agents on one Zenoh session.

    python -m cp_fusion_server.bench_e2e_agents ENDPOINT FIRST_ID N HZ SECONDS EXTENT_JSON SEED

Each agent moves on a small circle around its home, with 10 parked cars near it in its CPMs and a
360° 50 m sensor, and publishes on the zone-routed key of its position (``cp-agent --zone-m``).
"""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

from cp_schemas import codec, keys, models
from cp_schemas.bus import Bus, BusConfig
from cp_schemas.geometry import tiles

SCENARIO = "e2e"
SENSOR_RANGE_M = 50.0
ZONE_M = 50.0
PARKED_CARS = 10
BURST_S = 0.002
RADIUS_M, SPEED_MPS = 10.0, 8.0  # each agent circles its home


def publisher_split(n_agents: int) -> list[tuple[int, int]]:
    """(first station id, count) of each of the two publisher processes of ``n_agents``."""
    half = (n_agents + 1) // 2
    return [(1, half), (1 + half, n_agents - half)]


def move_on_circle(cpm: dict, home: tuple[float, float, float], t_s: float) -> dict:
    """Set the CPM dict's originating vehicle to its place on the circle round ``home`` (x, y,
    phase) after ``t_s`` seconds; returns the vehicle's dict."""
    hx, hy, phase = home
    a = phase + SPEED_MPS / RADIUS_M * t_s
    ov: dict = cpm["originating_vehicle"]
    ov.update(
        x=hx + RADIUS_M * math.cos(a),
        y=hy + RADIUS_M * math.sin(a),
        yaw=math.remainder(a + math.pi / 2, 2 * math.pi),
        vx=-SPEED_MPS * math.sin(a),
        vy=SPEED_MPS * math.cos(a),
    )
    return ov


def _agent_templates(ids: list[int], extent: tiles.Tile, seed: int) -> list[dict]:
    """Each agent: home on the map, 10 parked cars within 40 m of it, as CPM dicts to restamp."""
    rng = np.random.default_rng(seed)
    xmin, ymin, xmax, ymax = extent
    out = []
    for sid in ids:
        hx, hy = rng.uniform([xmin + 10, ymin + 10], [xmax - 10, ymax - 10])
        cars = [
            models.PerceivedObject(
                object_id=k,
                x=float(np.clip(hx + dx, xmin, xmax)),
                y=float(np.clip(hy + dy, ymin, ymax)),
                yaw=float(yaw),
            )
            for k, (dx, dy, yaw) in enumerate(rng.uniform([-40, -40, -3], [40, 40, 3], (PARKED_CARS, 3)))
        ]
        cpm = models.CPM(
            header=models.Header(station_id=sid, generation_time_ns=0, seq=0),
            originating_vehicle=models.OriginatingVehicle(x=hx, y=hy, x_std=0.2, y_std=0.2, yaw_std=0.02),
            sensors=[models.SensorInfo(fov_deg=360.0, range_m=SENSOR_RANGE_M)],
            objects=cars,
        )
        d = json.loads(codec.encode(cpm))
        d["_home"] = (hx, hy, rng.uniform(0, 2 * math.pi))
        out.append(d)
    return out


def _publisher(endpoint: str, first_id: int, n: int, hz: float, seconds: float, extent: tiles.Tile, seed: int) -> None:
    """n agents on one session, each at ``hz``, staggered, on the zone-routed key of their position;
    prints {sent, bytes, zones: {"ix_iy": count}} as JSON at the end."""
    import pydantic_core

    bus = Bus(BusConfig(mode="client", connect=[endpoint]))
    ids = list(range(first_id, first_id + n))
    for sid in ids:  # cp-fusion admits only stations with a liveliness token, like a live agent's
        bus.declare_alive(SCENARIO, "agent", sid)
    agents = _agent_templates(ids, extent, seed + first_id)
    zones: dict[str, int] = {}
    time.sleep(1.0)
    period = 1.0 / hz
    homes = [d.pop("_home") for d in agents]
    t0 = time.monotonic() + 0.2
    sent = nbytes = 0
    for k in range(int(seconds * hz)):
        for i, d in enumerate(agents):
            # staggered over the period; agents due within BURST_S go out together (one wake-up
            # instead of one per agent: 250 agents at 10 Hz would wake this process every 0.4 ms);
            # the stamp is taken when each is sent, so the ages are not biased
            due = t0 + k * period + i * period / n
            if (wait := due - time.monotonic()) > BURST_S:
                time.sleep(wait)
            ov = move_on_circle(d, homes[i], k * period)
            d["header"].update(seq=k, generation_time_ns=time.time_ns())
            payload = pydantic_core.to_json(d)
            zone = keys.zone_of(ov["x"], ov["y"], ZONE_M)
            bus.publisher(keys.cpm(SCENARIO, ids[i], zone)).put(payload)
            zones[keys.zone_chunk(zone)] = zones.get(keys.zone_chunk(zone), 0) + 1
            sent += 1
            nbytes += len(payload)
    time.sleep(0.5)
    print(json.dumps({"sent": sent, "bytes": nbytes, "zones": zones}), flush=True)
    bus.close()


if __name__ == "__main__":
    _publisher(
        sys.argv[1],
        int(sys.argv[2]),
        int(sys.argv[3]),
        float(sys.argv[4]),
        float(sys.argv[5]),
        tuple(json.loads(sys.argv[6])),
        int(sys.argv[7]),
    )
