"""Synthetic, valid wire messages for tests and benchmarks (deterministic under a seed)."""

from __future__ import annotations

import base64
import math

import numpy as np

from cp_schemas import models


def cpm(
    station_id: int, seq: int, t_ns: int, n_objects: int = 30, rng: np.random.Generator | None = None
) -> models.CPM:
    rng = rng or np.random.default_rng(station_id * 100003 + seq)
    ang = 2 * math.pi * station_id / 100.0
    x, y = 80.0 * math.cos(ang), 80.0 * math.sin(ang)
    pts = rng.uniform(-40.0, 40.0, size=(n_objects, 2))
    return models.CPM(
        header=models.Header(station_id=station_id, generation_time_ns=t_ns, seq=seq),
        originating_vehicle=models.OriginatingVehicle(x=x, y=y, vx=5.0, vy=0.0, yaw=ang, x_std=0.3, y_std=0.3),
        sensors=[models.SensorInfo(fov_deg=120.0, range_m=50.0)],
        objects=[
            models.PerceivedObject(
                object_id=i,
                x=x + float(p[0]),
                y=y + float(p[1]),
                vx=1.0,
                yaw=0.1 * i,
                x_std=0.2,
                y_std=0.2,
                existence_confidence=0.9,
            )
            for i, p in enumerate(pts)
        ],
    )


def foxglove_grid(
    t_ns: int,
    width: int,
    height: int,
    res: float,
    values: np.ndarray,
    name: str,
    numeric: models.NumericType,
    origin=(-100.0, -100.0),
) -> models.FoxgloveGrid:
    cell = models.NUMERIC_SIZE[numeric]
    return models.FoxgloveGrid(
        timestamp=models.Time.from_ns(t_ns),
        frame_id="map",
        pose=models.Pose(position=models.Vector3(x=origin[0], y=origin[1], z=0.0)),
        column_count=width,
        cell_size=models.Vector2(x=res, y=res),
        row_stride=width * cell,
        cell_stride=cell,
        fields=[models.PackedElementField(name=name, offset=0, type=numeric)],
        data=base64.b64encode(np.ascontiguousarray(values).tobytes()).decode(),
    )


def fused_grid(
    seq: int, t_ns: int, size: int = 200, res: float = 1.0, region: str = "main", rng: np.random.Generator | None = None
) -> models.FusedGrid:
    rng = rng or np.random.default_rng(seq)
    p = rng.random((size, size), dtype=np.float32).astype("<f4")
    return models.FusedGrid(
        header=models.RegionHeader(region=region, generation_time_ns=t_ns, seq=seq),
        grid=foxglove_grid(t_ns, size, size, res, p, "occupancy", models.NumericType.FLOAT32),
    )


def uncertainty_map(
    seq: int, t_ns: int, size: int = 200, res: float = 1.0, region: str = "main", rng: np.random.Generator | None = None
) -> models.UncertaintyMap:
    rng = rng or np.random.default_rng(seq + 7)
    u = (rng.random((size, size)) < 0.2).astype(np.uint8)
    return models.UncertaintyMap(
        header=models.RegionHeader(region=region, generation_time_ns=t_ns, seq=seq),
        grid=foxglove_grid(t_ns, size, size, res, u, "uncertain", models.NumericType.UINT8),
        band=0.1,
        uncertain_fraction=float(u.mean()),
    )


def truth(step: int, t_ns: int, n: int = 20) -> models.GroundTruth:
    return models.GroundTruth(
        time_ns=t_ns,
        step=step,
        vehicles=[
            models.VehicleState(
                vehicle_id=f"v{i}",
                station_id=i if i % 2 == 0 else None,
                x=float(i),
                y=float(-i),
                yaw=0.2,
                length=4.5,
                width=1.8,
                connected=i % 2 == 0,
            )
            for i in range(n)
        ],
    )
