"""Sensing: every connected agent's report at every step, through the wire model."""

from __future__ import annotations

import numpy as np

from cp_fusion_server.adapters import agent_input
from sim_bridge.world.sensors import SensorScene, VirtualSensor
from sim_bridge.world.wire import agent_view

from .world import EvalParams, World, misbehaving_station

__all__ = ["sense", "sense_views"]


def sense(world: World, p: EvalParams, noise: float, misbehave: bool = False) -> list[dict]:
    """Every connected agent's report at every step: list (step) of {station: AgentInput}."""
    # through the wire model, as a live agent sends it
    return [{s: agent_input(v) for s, v in fr.items()} for fr in sense_views(world, p, noise, misbehave)]


def sense_views(world: World, p: EvalParams, noise: float, misbehave: bool = False) -> list[dict]:
    """Every connected agent's wire view at every step: list (step) of {station: AgentView}."""
    base = p.sensor.model_copy(update={"loc_std": float(noise)})
    bad = misbehaving_station(world) if misbehave else None
    sensors = {}
    for s in world.stations:
        cfg = base
        if s == bad:
            cfg = base.model_copy(update={"loc_bias_x": p.misbehave_bias[0], "loc_bias_y": p.misbehave_bias[1]})
        sensors[s] = VirtualSensor(s, cfg, seed=p.seed)
    out = []
    step_ns = int(round(world.step_s * 1e9))
    for k, t in enumerate(world.tables):
        idx = np.flatnonzero(t["connected"])
        fr = {}
        if len(idx):
            scene = SensorScene(t)
            for i in idx:
                s = int(t["station_id"][i])
                obs = sensors[s].observe(scene, int(i), world.occluders, time_ns=(k + 1) * step_ns)
                fr[s] = agent_view(obs)
        out.append(fr)
    return out
