"""cp-fusion's configuration: one tree of typed sections, one name per setting.

``ServerConfig`` nests its sections (``bus``, ``region``, ``admission``, ``fusion``,
``output``, ``run``); the flag of a setting is its path (``--fusion.particles.count``), and
``fusion`` is the core's own ``FusionParams``, so a setting keeps its name from the flag to
the kernel. The defaults are the shipped, evaluated configuration; ``ServerConfig().
fusion_config()`` equals ``FusionConfig(grid=...)``. The whole tree but the bus is recorded in
each reliability report, so ``cp-log reproduce`` rebuilds the same core from a log.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from cp_schemas import cli, models
from cp_schemas.bus_config import BusConfig
from cp_schemas.geometry import tiles
from cp_schemas.geometry.grid import GridSpec

from . import adapters
from .core.pipeline import FusionConfig, FusionParams

__all__ = ["AdmissionConfig", "OutputConfig", "RegionConfig", "RunConfig", "ServerConfig", "SECTIONS"]


class RegionConfig(BaseModel):
    """The region the server owns: its grid, or its tile of the map, and the static occluders."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field("main", description="region name (several servers can split an area)")
    center: tuple[float, float] = Field((0.0, 0.0), description="centre X,Y of the region's square grid, map metres")
    grid_size: int = Field(400, ge=8, le=4096, description="cells per side (N of the N x N grid)")
    resolution: float = Field(0.5, gt=0.0, le=10.0, description="cell size, metres")
    tile: tuple[float, float, float, float] | None = Field(
        None,
        description="XMIN,YMIN,XMAX,YMAX: own this rectangle of the map instead of center/grid_size (region "
        "sharding); its grid is the tile grown by overlap_m on every side",
    )
    overlap_m: float = Field(
        0.0,
        ge=0.0,
        le=1000.0,
        description="grow the tile's grid by this margin (at least the agents' sensor range: exact seams)",
    )
    zone_m: float = Field(
        0.0,
        ge=0.0,
        le=10000.0,
        description="with a tile: subscribe only to the CPM zones (cp-agent --zone-m, same value) near the tile",
    )
    static_map: str = Field(
        "none",
        description="static occluders: none, truth (the simulator's ground-truth polygons), or a file of polygons in "
        "map metres (SUMO .poly.xml or GeoJSON; its hash goes into the config)",
    )
    static_map_sha256: str | None = Field(None, description="static_map FILE: the file's hash (checked on reproduce)")

    @field_validator("tile", mode="before")
    @classmethod
    def _tile(cls, value: object) -> object:
        """``XMIN,YMIN,XMAX,YMAX`` (text or numbers): a tile with area (tiles.parse_tile's checks)."""
        if value is None:
            return None
        text = value if isinstance(value, str) else ",".join(map(str, value))  # type: ignore[call-overload]
        return tiles.parse_tile(text)

    @field_validator("center", mode="before")
    @classmethod
    def _center(cls, value: object) -> object:
        if isinstance(value, str):
            try:
                x, y = (float(v) for v in value.split(","))
            except ValueError:
                raise ValueError(f"must be X,Y, got {value!r}") from None
            return (x, y)
        return value

    def grid_spec(self) -> GridSpec:
        if self.tile is None:
            return adapters.grid_spec_for(self.center[0], self.center[1], self.grid_size, self.resolution)
        return tiles.tile_grid_spec(self.tile, self.overlap_m, self.resolution)


class AdmissionConfig(BaseModel):
    """What a CPM must pass before the server keeps anything of it (admission.py)."""

    model_config = ConfigDict(extra="forbid")

    max_age_ms: float = Field(500.0, gt=0.0, description="CPMs older than this at fusion time are stale (too_old)")
    max_future_ms: float = Field(
        500.0, ge=0.0, description="CPMs stamped more than this ahead of the run clock are rejected (future_stamp)"
    )
    admit: str = Field(
        "alive",
        description="which stations may have state: alive (a liveliness token, cp-agent declares one), ids:1,2 "
        "(an allow-list), any (e.g. CPMs from cp-replay)",
    )
    max_stations: int = Field(
        256, ge=1, le=models.MAX_AGENTS, description="at most this many stations have state at once (station_cap)"
    )
    evict_after_s: float = Field(10.0, gt=0.0, description="drop the state of a station silent for this long")


class OutputConfig(BaseModel):
    """When grids go out, on which clock, and how they are packed on the wire."""

    model_config = ConfigDict(extra="forbid")

    period_ms: float = Field(100.0, ge=5.0, le=10000.0, description="fusion period")
    clock: Literal["auto", "wall", "sim"] = Field(
        "auto", description="run clock: the simulator's Clock messages (sim), UTC (wall), or sim when present (auto)"
    )
    stamp: Literal["now", "sim-step"] = Field(
        "sim-step",
        description="a grid's time: now (the run clock at the step) or sim-step (the simulator's latest step while "
        "its clock flows; CPMs are compensated to it; a period without a new step publishes nothing)",
    )
    grid_encoding: Literal["float32", "float32+zstd", "u8", "u8+zstd"] = Field(
        "u8+zstd",
        description="fused grid on the wire: float32, or uint8 probability q/254 (|error| <= 1/508); +zstd "
        "compresses it (a mostly unknown 1000x1000 grid is a few kB)",
    )


class RunConfig(BaseModel):
    """How this process runs: worker processes, duration, replay following, status lines."""

    model_config = ConfigDict(extra="forbid")

    workers: int = Field(
        0,
        ge=0,
        le=64,
        description="N worker processes compute a share of the agents' fields of view in each step of 8 or more "
        "agents (0: all in this process; the grids are the same either way)",
    )
    duration_s: float = Field(0.0, ge=0.0, description="stop after this many seconds (0: run on)")
    follow: str | None = Field(
        None,
        description="REGION: instead of a timer, step on REGION's grids as they arrive (from cp-replay of a log), "
        "each step redone with exactly the CPMs it names; publish under region.name",
    )
    status_every_s: float = Field(5.0, gt=0.0, description="seconds between status lines")


SECTIONS = ("bus", "region", "admission", "fusion", "output", "run")


class ServerConfig(BaseModel):
    """Everything a fusion server needs: the scenario and one section per job."""

    model_config = ConfigDict(extra="forbid")

    scenario: str = Field(cli.DEFAULT_SCENARIO, description="the key space cp/<scenario>/... of this run")
    bus: BusConfig = Field(default_factory=BusConfig, description="how the server joins the bus (not recorded)")
    region: RegionConfig = Field(default_factory=RegionConfig)
    admission: AdmissionConfig = Field(default_factory=AdmissionConfig)
    fusion: FusionParams = Field(default_factory=FusionParams, description="the core's settings (FusionParams)")
    output: OutputConfig = Field(default_factory=OutputConfig)
    run: RunConfig = Field(default_factory=RunConfig)

    def grid_spec(self) -> GridSpec:
        return self.region.grid_spec()

    def fusion_config(self) -> FusionConfig:
        """The core's configuration: the ``fusion`` section on the region's grid."""
        return FusionConfig(grid=self.grid_spec(), **dict(self.fusion))

    def recorded_json(self) -> str:
        """The tree as each reliability report records it (the bus is the deployment's, not the run's)."""
        return self.model_dump_json(exclude={"bus"})
