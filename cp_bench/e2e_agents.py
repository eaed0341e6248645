"""The virtual agents of ``cp-bench e2e``: one publisher process, ``n`` agents on one Zenoh session.

    python -m cp_bench.e2e_agents ENDPOINT FIRST_ID N HZ SECONDS EXTENT_JSON SEED

Each agent moves on a small circle around its home, with 10 parked cars near it in its CPMs and a
360° 50 m sensor, and publishes on the zone-routed key of its position (``cp-agent --zone-m``)
through cp-agent's own sender (``cp_agent.sender.CpmSender``: generation, sequence numbers,
zone key, link thread), so the bench's CPMs are made and sent the way a live agent's are.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from cp_agent.generation import cpm_from_view
from cp_agent.link import LinkConfig
from cp_agent.sender import CpmSender
from cp_schemas import keys, models
from cp_schemas.bus import Bus, BusConfig
from cp_schemas.geometry import tiles

SCENARIO = "e2e"
SENSOR_RANGE_M = 50.0
ZONE_M = 50.0
PARKED_CARS = 10
BURST_S = 0.002
RADIUS_M, SPEED_MPS = 10.0, 8.0  # each agent circles its home
# The loop below is the agents' rate (staggered, in bursts of BURST_S); the sender's own rate
# gate is opened to its ceiling so it never holds back a CPM the loop sends a little early.
OPEN_GATE = LinkConfig(rate_hz=1000.0)


def publisher_split(n_agents: int) -> list[tuple[int, int]]:
    """(first station id, count) of each of the two publisher processes of ``n_agents``."""
    half = (n_agents + 1) // 2
    return [(1, half), (1 + half, n_agents - half)]


def pose_on_circle(home: tuple[float, float, float], t_s: float) -> dict[str, float]:
    """The agent's x, y, yaw, vx, vy on its circle round ``home`` (x, y, phase) after ``t_s`` s."""
    hx, hy, phase = home
    a = phase + SPEED_MPS / RADIUS_M * t_s
    return {
        "x": hx + RADIUS_M * math.cos(a),
        "y": hy + RADIUS_M * math.sin(a),
        "yaw": math.remainder(a + math.pi / 2, 2 * math.pi),
        "vx": -SPEED_MPS * math.sin(a),
        "vy": SPEED_MPS * math.cos(a),
    }


@dataclass
class Agent:
    """One virtual agent: its first view (parked cars, sensor, ego at home) and its circle."""

    view: models.AgentView
    home: tuple[float, float, float]

    @property
    def station_id(self) -> int:
        return self.view.station_id

    def at(self, t_s: float, time_ns: int) -> models.AgentView:
        """The agent's view ``t_s`` s into its drive, stamped ``time_ns``."""
        ego = self.view.ego.model_copy(update=pose_on_circle(self.home, t_s))
        return self.view.model_copy(update={"time_ns": time_ns, "ego": ego})

    def cpm(self, t_s: float, time_ns: int, seq: int) -> models.CPM:
        """The CPM the agent's sender makes of its view at ``t_s`` (the capacity probe's input)."""
        return cpm_from_view(self.at(t_s, time_ns), seq=seq, generation_time_ns=time_ns)


def make_agents(ids: list[int], extent: tiles.Tile, seed: int) -> list[Agent]:
    """Each agent: home on the map, 10 parked cars within 40 m of it."""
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
        view = models.AgentView(
            station_id=sid,
            time_ns=0,
            ego=models.OriginatingVehicle(x=hx, y=hy, x_std=0.2, y_std=0.2, yaw_std=0.02),
            sensors=[models.SensorInfo(fov_deg=360.0, range_m=SENSOR_RANGE_M)],
            objects=cars,
        )
        out.append(Agent(view, (float(hx), float(hy), float(rng.uniform(0, 2 * math.pi)))))
    return out


def _publisher(endpoint: str, first_id: int, n: int, hz: float, seconds: float, extent: tiles.Tile, seed: int) -> None:
    """n agents on one session, each at ``hz``, staggered, each through its own ``CpmSender``;
    prints {sent, bytes, zones: {"ix_iy": count}} as JSON at the end."""
    bus = Bus(BusConfig(mode="client", connect=[endpoint]))
    fleet = make_agents(list(range(first_id, first_id + n)), extent, seed + first_id)
    for a in fleet:  # cp-fusion admits only stations with a liveliness token, like a live agent's
        bus.declare_alive(SCENARIO, "agent", a.station_id)
    senders = [CpmSender(bus, SCENARIO, a.station_id, OPEN_GATE, zone_m=ZONE_M) for a in fleet]
    zones: dict[str, int] = {}
    time.sleep(1.0)
    period = 1.0 / hz
    t0 = time.monotonic() + 0.2
    for k in range(int(seconds * hz)):
        for i, (agent, sender) in enumerate(zip(fleet, senders)):
            # staggered over the period; agents due within BURST_S go out together (one wake-up
            # instead of one per agent: 250 agents at 10 Hz would wake this process every 0.4 ms);
            # the stamp is taken when each is generated, so the ages are not biased
            due = t0 + k * period + i * period / n
            if (wait := due - time.monotonic()) > BURST_S:
                time.sleep(wait)
            cpm = sender.offer(agent.at(k * period, time.time_ns()))
            assert cpm is not None, "the open gate passes every CPM"
            zone = keys.zone_chunk(keys.zone_of(cpm.originating_vehicle.x, cpm.originating_vehicle.y, ZONE_M))
            zones[zone] = zones.get(zone, 0) + 1
    for s in senders:
        s.close(flush=True)
    time.sleep(0.5)
    sent = sum(s.stats.sent for s in senders)
    print(json.dumps({"sent": sent, "bytes": sum(s.submitted_bytes for s in senders), "zones": zones}), flush=True)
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
