"""One valid sample of every wire model (shared by tests and benchmarks)."""

from __future__ import annotations

import math

import numpy as np

from cp_schemas import grids, models


def cpm(station_id: int = 7, seq: int = 1, t_ns: int = 1_700_000_000_000_000_000, n_objects: int = 30) -> models.CPM:
    return models.CPM(
        header=models.Header(station_id=station_id, generation_time_ns=t_ns, seq=seq),
        originating_vehicle=models.OriginatingVehicle(
            x=12.5, y=-3.25, vx=8.0, vy=0.5, yaw=0.06, yaw_rate=0.01, x_std=0.3, y_std=0.3, yaw_std=0.02
        ),
        sensors=[models.SensorInfo(fov_deg=360.0, range_m=50.0)],
        objects=[
            models.PerceivedObject(
                object_id=i,
                x=20.0 + i,
                y=5.0 - 0.5 * i,
                vx=3.0,
                vy=-1.0,
                yaw=math.atan2(-1, 3),
                existence_confidence=0.9,
                measurement_age_ms=-20,
            )
            for i in range(n_objects)
        ],
    )


def view(station_id: int = 7) -> models.AgentView:
    c = cpm(station_id)
    return models.AgentView(
        station_id=station_id,
        time_ns=c.header.generation_time_ns,
        ego=c.originating_vehicle,
        sensors=c.sensors,
        objects=c.objects,
    )


def view_trace(path, n: int = 600, station_id: int = 0):
    """A replay-file source for cp-agent (``--source replay-file PATH``): ``n`` views 100 ms apart."""
    with open(path, "w") as fh:
        for i in range(n):
            fh.write(view(station_id).model_copy(update={"time_ns": i * 100_000_000}).model_dump_json() + "\n")
    return path


def _grid(field: str, arr: np.ndarray) -> models.FoxgloveGrid:
    return grids.grid_from_array(
        arr, field=field, origin_x=-50.0, origin_y=-50.0, resolution=0.5, stamp_ns=1_700_000_000_000_000_000
    )


def fused_grid() -> models.FusedGrid:
    p = np.linspace(0, 1, 40 * 30, dtype=np.float32).reshape(30, 40)
    return models.FusedGrid(
        header=models.RegionHeader(generation_time_ns=1_700_000_000_000_000_000, seq=3, agents=[1, 2, 3]),
        grid=_grid("occupancy", p),
    )


def uncertainty_map() -> models.UncertaintyMap:
    u = (np.arange(30 * 40).reshape(30, 40) % 3 == 0).astype(np.uint8)
    return models.UncertaintyMap(
        header=models.RegionHeader(generation_time_ns=1_700_000_000_000_000_000, seq=3),
        grid=_grid("uncertain", u),
        band=0.1,
        uncertain_fraction=float(u.mean()),
    )


def reliability_report() -> models.ReliabilityReport:
    return models.ReliabilityReport(
        header=models.RegionHeader(generation_time_ns=1_700_000_000_000_000_000, seq=3, agents=[1, 2]),
        agents=[
            models.AgentReliability(
                station_id=1,
                position_std_m=0.2,
                localization_reliable=True,
                disagreement_cells=12,
                disagreement_one_vs_one=12,
                against=[models.Conflict(other=2, cells=12)],
                summary="2.2: 12 cells vs 2",
            )
        ],
        uncertain_fraction=0.3,
        fov_coverage=0.7,
        inputs=models.InputHealth(received=100, rejected={"not_finite:objects.0.x": 2}),
        timings_ms={"fov": 1.5},
    )


def ground_truth() -> models.GroundTruth:
    return models.GroundTruth(
        time_ns=1_700_000_000_000_000_000,
        step=10,
        vehicles=[
            models.VehicleState(
                vehicle_id="cv1", station_id=1, x=1.0, y=2.0, yaw=0.5, vx=3.0, length=4.5, width=1.8, connected=True
            ),
            models.VehicleState(vehicle_id="f0.3", x=-5.0, y=2.0, yaw=-1.0, length=4.0, width=1.7),
        ],
        occluders=[models.Occluder(occluder_id="b1", points=[(0, 0), (10, 0), (10, 10), (0, 10)])],
    )


def truth_grid() -> models.TruthGrid:
    occ = np.zeros((30, 40), dtype=np.uint8)
    occ[10:14, 5:14] = 1
    return models.TruthGrid(time_ns=1_700_000_000_000_000_000, step=10, grid=_grid("occupied", occ))


def clock() -> models.Clock:
    return models.Clock(
        time_ns=1_700_000_000_000_000_000,
        wall_time_ns=1_700_000_000_000_000_001,
        step=10,
        step_length_s=0.1,
        pace="realtime",
    )


ALL = {
    "cpm": cpm,
    "view": view,
    "grid": fused_grid,
    "uncertainty": uncertainty_map,
    "reliability": reliability_report,
    "truth": ground_truth,
    "truthgrid": truth_grid,
    "clock": clock,
}
