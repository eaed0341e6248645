"""Synthetic fusion scenes: the inputs ``cp-bench fusion`` times the core on, and the tests'
scenes of many agents (``synthetic_scene``; ``advance`` moves one on by a time step)."""

from __future__ import annotations

import math

import numpy as np

from cp_fusion_server.core import AgentInput, GridSpec


def synthetic_scene(
    spec: GridSpec,
    n_agents: int,
    n_objects: int = 30,
    sensor_range: float = 50.0,
    seed: int = 0,
    t_ns: int = 0,
    noise: float = 0.05,
) -> list[AgentInput]:
    """Agents spread over the area; each reports the world vehicles (other agents included)
    within range, nearest first, at most ``n_objects``, with small position noise. The world
    holds about ``n_objects`` vehicles per sensor disk (at least the agents themselves)."""
    rng = np.random.default_rng(seed)
    xmin, ymin, xmax, ymax = spec.extent
    area = (xmax - xmin) * (ymax - ymin)
    disk = min(math.pi * sensor_range**2, area)
    n_world = max(n_agents + 1, int(math.ceil(n_objects * area / disk)) + 1)
    xy = rng.uniform([xmin + 2, ymin + 2], [xmax - 2, ymax - 2], size=(n_world, 2))
    yaw = rng.uniform(-math.pi, math.pi, n_world)
    speed = rng.uniform(0, 12, n_world)
    world = np.column_stack(
        [
            xy,
            speed * np.cos(yaw),
            speed * np.sin(yaw),
            yaw,
            np.full(n_world, 4.5),
            np.full(n_world, 1.8),
            np.ones(n_world),
        ]
    )
    agents = []
    for k in range(n_agents):
        d = np.hypot(world[:, 0] - world[k, 0], world[:, 1] - world[k, 1])
        d[k] = np.inf
        near = np.argsort(d)[:n_objects]
        near = near[d[near] <= sensor_range]
        obj = world[near].copy()
        obj[:, :2] += rng.normal(0, noise, (len(obj), 2))
        agents.append(
            AgentInput(
                station_id=k + 1,
                t_ns=t_ns,
                x=float(world[k, 0] + rng.normal(0, noise)),
                y=float(world[k, 1] + rng.normal(0, noise)),
                yaw=float(world[k, 4]),
                vx=float(world[k, 2]),
                vy=float(world[k, 3]),
                yaw_rate=0.0,
                pos_std=0.1,
                yaw_std=0.01,
                sensors=[(2 * math.pi, sensor_range, 0.0, 0.0, 0.0)],
                objects=obj,
            )
        )
    return agents


def advance(agents: list[AgentInput], dt_s: float) -> list[AgentInput]:
    """The scene ``dt_s`` later: every agent and reported object moved along its velocity."""
    out = []
    for a in agents:
        o = a.objects.copy()
        o[:, 0] += o[:, 2] * dt_s
        o[:, 1] += o[:, 3] * dt_s
        out.append(
            AgentInput(
                a.station_id,
                a.t_ns + int(dt_s * 1e9),
                a.x + a.vx * dt_s,
                a.y + a.vy * dt_s,
                a.yaw,
                a.vx,
                a.vy,
                a.yaw_rate,
                a.pos_std,
                a.yaw_std,
                a.length,
                a.width,
                a.sensors,
                o,
            )
        )
    return out
