"""Conversions between wire models (cp_schemas) and the pure core's inputs and outputs.

Kept apart from the core so the core never imports the wire contract, and shared by the
live server, reproduce, replay, the evaluator (its simulated views go through the wire model
too) and tests, so a CPM means the same thing everywhere.
"""

from __future__ import annotations

import math

import numpy as np

from cp_schemas import grids, models
from cp_schemas.geometry.grid import GridSpec
from cp_schemas.geometry.polygons import rasterize_polygons

from .core.pipeline import AgentInput, FusionOutput
from .core.reliability import ReliabilityReport as CoreReport

#: floors of the reported standard deviations (a report of exactly 0 would make the particle
#: filter's likelihood a spike; the filter has its own, lower floors)
MIN_POS_STD_M = 1e-3
MIN_YAW_STD_RAD = 1e-3


def sensors_of(sensors: list[models.SensorInfo]) -> list[tuple[float, float, float, float, float]]:
    return [(math.radians(s.fov_deg), s.range_m, s.mount_x, s.mount_y, s.mount_yaw) for s in sensors]


def objects_array(objects: list[models.PerceivedObject]) -> np.ndarray:
    """(n, 8) [x, y, vx, vy, yaw, length, width, existence_conf], the core's object layout."""
    if not objects:
        return np.zeros((0, 8))
    return np.array(
        [[o.x, o.y, o.vx, o.vy, o.yaw, o.length, o.width, o.existence_confidence] for o in objects], dtype=np.float64
    )


def agent_input(msg: models.CPM | models.AgentView, last_sensors: list[models.SensorInfo] | None = None) -> AgentInput:
    """The core's view of one CPM or AgentView (live, replayed, recorded or simulated: the one
    conversion, so a message means the same thing everywhere).

    Sensor container: the message's own, else ``last_sensors`` (the sender's last one: ETSI sends
    it at least once a second, not in every CPM), else none: no field of view is assumed for a
    sender that never said what it senses (its cells keep the prior; it is still localized).
    Standard deviations are floored at ``MIN_POS_STD_M`` / ``MIN_YAW_STD_RAD``."""
    if isinstance(msg, models.CPM):
        ov, sid, t_ns = msg.originating_vehicle, msg.header.station_id, msg.header.generation_time_ns
    else:
        ov, sid, t_ns = msg.ego, msg.station_id, msg.time_ns
    sens = msg.sensors or last_sensors or []
    return AgentInput(
        station_id=int(sid),
        t_ns=int(t_ns),
        x=ov.x,
        y=ov.y,
        yaw=ov.yaw,
        vx=ov.vx,
        vy=ov.vy,
        yaw_rate=ov.yaw_rate,
        pos_std=max(ov.x_std, ov.y_std, MIN_POS_STD_M),
        yaw_std=max(ov.yaw_std, MIN_YAW_STD_RAD),
        length=ov.length,
        width=ov.width,
        sensors=sensors_of(sens),
        objects=objects_array(msg.objects),
    )


def region_header(
    region: str,
    t_ns: int,
    seq: int,
    agents: list[int],
    inputs: list[models.InputRef] | None = None,
    tile: tuple[float, float, float, float] | None = None,
) -> models.RegionHeader:
    return models.RegionHeader(
        region=region,
        generation_time_ns=t_ns,
        seq=seq % 2**32,
        agents=agents,
        inputs=inputs or [],
        tile=list(tile or []),
    )


def input_refs(cpms: list[models.CPM]) -> list[models.InputRef]:
    return [
        models.InputRef(
            station_id=c.header.station_id, seq=c.header.seq, generation_time_ns=c.header.generation_time_ns
        )
        for c in cpms
    ]


def fused_grid_msg(
    out: FusionOutput,
    region: str,
    seq: int,
    tracking: str,
    inputs: list[models.InputRef] | None = None,
    encoding: str = "float32",
    tile: tuple[float, float, float, float] | None = None,
) -> models.FusedGrid:
    """``encoding``: a ``cp_schemas.grids.ENCODINGS`` name (``cp-fusion --grid-encoding``);
    ``tile``: the part of the grid the region owns (region sharding)."""
    s = out.spec
    quantization, compression = grids.ENCODINGS[encoding]
    return models.FusedGrid(
        header=region_header(region, out.t_ns, seq, out.station_ids, inputs, tile),
        grid=grids.grid_from_array(
            out.probability.astype(np.float32),
            field="occupancy",
            origin_x=s.origin_x,
            origin_y=s.origin_y,
            resolution=s.resolution,
            stamp_ns=out.t_ns,
            quantization=quantization,
            compression=compression,
        ),
        tracking=tracking,
    )


def uncertainty_msg(
    out: FusionOutput,
    region: str,
    seq: int,
    band: float,
    encoding: str = "float32",
    tile: tuple[float, float, float, float] | None = None,
) -> models.UncertaintyMap:
    """The 0/1 uncertain mask; compressed when the fused grid's ``encoding`` is."""
    s = out.spec
    return models.UncertaintyMap(
        header=region_header(region, out.t_ns, seq, out.station_ids, tile=tile),
        grid=grids.grid_from_array(
            out.uncertain.astype(np.uint8),
            field="uncertain",
            origin_x=s.origin_x,
            origin_y=s.origin_y,
            resolution=s.resolution,
            stamp_ns=out.t_ns,
            compression=grids.ENCODINGS[encoding][1],
        ),
        band=band,
        uncertain_fraction=float(out.uncertain_fraction),
    )


def agent_reliability(r: CoreReport, age_ms: float = 0.0) -> models.AgentReliability:
    against: dict[int, int] = {}
    for other, n in list(r.check21_against.items()) + list(r.check22_against.items()):
        against[int(other)] = against.get(int(other), 0) + int(n)
    return models.AgentReliability(
        station_id=r.station_id,
        age_ms=float(np.clip(age_ms, -1e7, 1e7)),
        position_std_m=float(min(r.pos_sigma, 1e6)),
        localization_reliable=bool(r.localization_ok),
        self_contradicting_objects=len(r.self_contradicting_objects),
        self_contradicting_cells=int(r.self_contradiction_cells),
        unseen_by_others_cells=int(r.check21_cells),
        unseen_one_vs_one=int(r.check21_one_vs_one),
        unseen_one_vs_more=int(r.check21_one_vs_more),
        disagreement_cells=int(r.check22_cells),
        disagreement_one_vs_one=int(r.check22_one_vs_one),
        disagreement_one_vs_more=int(r.check22_one_vs_more),
        against=[models.Conflict(other=k, cells=v) for k, v in sorted(against.items())],
        trust=float(np.clip(r.trust_weight, 0.0, 1.0)),
        excluded=bool(r.excluded),
        screen_flags=list(r.screen_flags),
        summary=r.describe()[:4096],
    )


def static_map(spec: GridSpec, occluders: list[models.Occluder]) -> np.ndarray:
    """Bool grid of the static occluders (buildings, walls) of a ground-truth message."""
    return rasterize_polygons(spec, [np.asarray(o.xy(), dtype=float) for o in occluders]).astype(bool)


def grid_spec_for(center_x: float, center_y: float, size: int, resolution: float) -> GridSpec:
    half = size * resolution / 2.0
    return GridSpec(origin_x=center_x - half, origin_y=center_y - half, resolution=resolution, width=size, height=size)
