"""Arrays -> wire models (cp_schemas): AgentView, GroundTruth, Clock."""

from __future__ import annotations

import time

import numpy as np

from cp_schemas import models

from .sensors import AgentObservation, Occluders

__all__ = ["agent_view", "ground_truth", "clock", "occluder_models"]

_SPEED = models.SPEED
_YAW_RATE = models.YAW_RATE


def _c(v: float, lim: float) -> float:
    return float(min(max(float(v), -lim), lim))


def agent_view(obs: AgentObservation) -> models.AgentView:
    e = obs.ego
    s = obs.sensor
    ego = models.OriginatingVehicle(
        x=float(e[0]),
        y=float(e[1]),
        yaw=float(e[2]),
        vx=_c(e[3], _SPEED),
        vy=_c(e[4], _SPEED),
        yaw_rate=_c(e[5], _YAW_RATE),
        length=float(e[6]),
        width=float(e[7]),
        x_std=obs.ego_std["x_std"],
        y_std=obs.ego_std["y_std"],
        yaw_std=obs.ego_std["yaw_std"],
        speed_std=obs.ego_std["speed_std"],
    )
    sensor = models.SensorInfo(
        sensor_id=0,
        sensor_type="fusion",
        fov_deg=s.fov_deg,
        range_m=s.range_m,
        mount_x=s.mount_x,
        mount_y=s.mount_y,
        mount_yaw=s.mount_yaw,
    )
    objs = [
        models.PerceivedObject(
            object_id=int(oid),
            x=float(o[0]),
            y=float(o[1]),
            vx=_c(o[2], _SPEED),
            vy=_c(o[3], _SPEED),
            yaw=float(o[4]),
            length=float(o[5]),
            width=float(o[6]),
            x_std=s.pos_std,
            y_std=s.pos_std,
            existence_confidence=float(o[7]),
        )
        for o, oid in zip(obs.objects, obs.object_ids)
    ]
    return models.AgentView(station_id=obs.station_id, time_ns=obs.time_ns, ego=ego, sensors=[sensor], objects=objs)


def occluder_models(occ: Occluders) -> list[models.Occluder]:
    out = []
    for oid, p in zip(occ.ids, occ.polygons):
        pts = np.asarray(p, dtype=float)
        if len(pts) > 1 and np.allclose(pts[0], pts[-1]):
            pts = pts[:-1]
        if len(pts) < 3:
            continue
        out.append(
            models.Occluder(
                occluder_id=str(oid)[:128], points=[(float(x), float(y)) for x, y in pts[: models.MAX_POLYGON_POINTS]]
            )
        )
    return out


def ground_truth(vehicles: np.ndarray, time_ns: int, step: int, occluders: list[models.Occluder]) -> models.GroundTruth:
    vs = [
        models.VehicleState(
            vehicle_id=str(r["id"]),
            station_id=int(r["station_id"]) if r["connected"] else None,
            x=float(r["x"]),
            y=float(r["y"]),
            yaw=float(r["yaw"]),
            vx=_c(r["vx"], _SPEED),
            vy=_c(r["vy"], _SPEED),
            length=float(r["length"]),
            width=float(r["width"]),
            connected=bool(r["connected"]),
            real=bool(r["external"]),
        )
        for r in vehicles[: models.MAX_VEHICLES]
    ]
    return models.GroundTruth(time_ns=int(time_ns), step=int(step), vehicles=vs, occluders=occluders)


def truth_grid_msg(vehicles: np.ndarray, time_ns: int, step: int, spec) -> models.TruthGrid:
    """Ground-truth occupancy grid message (the fusion core's footprint rule)."""
    from cp_schemas import grids

    from .truth import truth_grid

    return models.TruthGrid(
        time_ns=int(time_ns),
        step=int(step),
        grid=grids.grid_from_array(
            truth_grid(vehicles, spec),
            field="occupied",
            origin_x=spec.origin_x,
            origin_y=spec.origin_y,
            resolution=spec.resolution,
            stamp_ns=int(time_ns),
            compression="zstd",
        ),
    )


def clock(time_ns: int, step: int, step_length_s: float, pace: str, rt_factor: float) -> models.Clock:
    return models.Clock(
        time_ns=int(time_ns),
        wall_time_ns=time.time_ns(),
        step=int(step),
        step_length_s=float(step_length_s),
        pace=pace,
        rt_factor=float(rt_factor),
    )
