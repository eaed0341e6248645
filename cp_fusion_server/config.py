"""cp-fusion's settings: one typed model for flags, settings files and the evaluator.

Every field is a ``cp-fusion`` flag; the whole model is recorded in each reliability report, so
``cp-log reproduce`` rebuilds the same core from a log.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from cp_schemas import cli, models
from cp_schemas.geometry import tiles

from . import adapters
from .core.bayes import SensorModel
from .core.coloc import CoopLocConfig
from .core.consensus import ConsensusConfig
from .core.evidence import EvidenceModel, SoftEvidence
from .core.pipeline import FusionConfig
from .core.registration import RegistrationConfig
from .core.screening import ScreeningConfig

__all__ = ["ServerConfig"]


class ServerConfig(BaseModel):
    """Everything a fusion server needs besides the bus; same fields as the CLI flags."""

    model_config = ConfigDict(extra="forbid")

    scenario: str = cli.DEFAULT_SCENARIO
    region: str = "main"
    center_x: float = 0.0
    center_y: float = 0.0
    grid_size: int = Field(400, ge=8, le=4096)
    resolution: float = Field(0.5, gt=0.0, le=10.0)
    tile: tuple[float, float, float, float] | None = Field(
        None,
        description="xmin, ymin, xmax, ymax: the part of the map this server owns (instead of "
        "center/grid_size); its grid is the tile grown by overlap_m on every side",
    )
    overlap_m: float = Field(
        0.0,
        ge=0.0,
        le=1000.0,
        description="margin round the tile: at least the "
        "agents' sensor range, so cells in the tile see every agent that sees them",
    )
    zone_m: float = Field(
        0.0,
        ge=0.0,
        le=10000.0,
        description="with a tile: subscribe only to the CPM zones "
        "(cp-agent --zone-m, same value) that meet the tile grown by overlap_m",
    )
    period_ms: float = Field(100.0, ge=5.0, le=10000.0)
    max_age_ms: float = Field(500.0, gt=0.0, description="CPMs older than this at fusion time are stale")
    max_future_ms: float = Field(500.0, ge=0.0, description="CPMs stamped further ahead are rejected")
    admit: str = Field("alive", description="alive (liveliness token) | any | ids:1,2,3")
    max_stations: int = Field(256, ge=1, le=models.MAX_AGENTS, description="stations with state at once")
    evict_after_s: float = Field(10.0, gt=0.0, description="a silent station's state is dropped after this")
    clock: Literal["auto", "wall", "sim"] = "auto"
    fusion_stamp: Literal["now", "sim-step"] = Field(
        "sim-step",
        description="a grid's time: now (the run clock at the step) or sim-step (the simulator's "
        "latest step while its clock flows: the grid describes a state the simulation had)",
    )
    static_map: str = Field("none", description="none | truth | a SUMO .poly.xml or GeoJSON file of occluders")
    static_map_sha256: str | None = Field(None, description="--static-map FILE: the file's hash (checked on reproduce)")
    tracking: Literal["reset", "predict"] = "reset"
    latency_compensation: bool = Field(
        True,
        description="move objects and poses to fusion time (CPMs are "
        "always older than it: link delay plus the period's phase)",
    )
    trust_weighting: bool = False
    screening: ScreeningConfig | None = Field(
        None, description="misbehaviour screening settings (None: off); a detected liar's evidence is removed"
    )
    dilation_m: float = Field(0.0, ge=0.0, le=5.0)
    uncertainty_band: float = Field(0.1, ge=0.0, le=0.5)
    cov_threshold_m: float = Field(0.5, gt=0.0)
    # the defaults are the evaluated live configuration (docs/evaluation.md, "The shipped default"):
    # the sensor model measured on a calibration run (roundabout, seed 1042, 30 m sensors), the
    # centre motion model (the wire's reference point is the vehicle centre), 1024 particles with
    # the optimal heading proposal and 0.15 m/√s process noise, soft
    # evidence, cross-agent box consensus moving the agents too, latency compensation, and grids
    # stamped at the simulator's steps while its clock flows (all chosen on the tuning seed 1)
    p_hit: float = Field(0.904, gt=0.5, lt=1.0, description="P(M=1 | A=1)")
    p_false_alarm: float = Field(0.0056, gt=0.0, lt=0.5, description="P(M=1 | A=0)")
    motion_model: Literal["paper", "centre"] = Field("centre", description="particle filter kinematics")
    particles: int = Field(1024, ge=8, le=65536, description="particles per agent's filter")
    pf_process_std: float = Field(0.15, ge=0.0, le=10.0, description="particle filter position process noise, m per √s")
    pf_yaw_proposal: Literal["prior", "optimal"] = Field(
        "optimal", description="particle headings: prior (bootstrap) or optimal (drawn given the reported heading)"
    )
    evidence: EvidenceModel = Field(
        default_factory=SoftEvidence,
        description="step 3's evidence model (a calibrated one carries its whole table and the table's hash)",
    )
    registration: bool = False
    cooperative_localization: bool = False
    object_consensus: Literal["off", "boxes", "agents"] = Field(
        "agents", description="cross-agent box consensus (core.consensus): off, boxes, or boxes and agents"
    )
    seed: int = 0
    grid_encoding: Literal["float32", "float32+zstd", "u8", "u8+zstd"] = Field(
        "u8+zstd",
        description="fused grid on the wire: float32 or uint8 probability (|error| <= 1/508), "
        "zstd-compressed or not (cp_schemas.grids)",
    )
    workers: int = Field(
        0,
        ge=0,
        le=64,
        description="worker processes that compute a share of the agents' fields of view each step "
        "(cp_fusion_server.view_workers; 0: all in this process); the grids are the same either way",
    )
    duration_s: float = 0.0
    follow: str | None = Field(
        None,
        description="step on another region's grids (replay): redo each recorded step with exactly the CPMs it names",
    )

    def grid_spec(self):
        if self.tile is None:
            return adapters.grid_spec_for(self.center_x, self.center_y, self.grid_size, self.resolution)
        return tiles.tile_grid_spec(self.tile, self.overlap_m, self.resolution)

    def fusion_config(self) -> FusionConfig:
        return FusionConfig(
            grid=self.grid_spec(),
            tracking_mode=self.tracking,
            sensor_model=SensorModel(p_m1_given_a1=self.p_hit, p_m1_given_a0=self.p_false_alarm),
            dilation_margin=self.dilation_m,
            uncertainty_band=self.uncertainty_band,
            cov_threshold=self.cov_threshold_m,
            latency_compensation=self.latency_compensation,
            trust_weighting=self.trust_weighting,
            screening=self.screening,
            motion_model=self.motion_model,
            n_particles=self.particles,
            pf_proc_std_xy=self.pf_process_std,
            pf_yaw_proposal=self.pf_yaw_proposal,
            evidence=self.evidence,
            registration=RegistrationConfig() if self.registration else None,
            cooperative_localization=CoopLocConfig() if self.cooperative_localization else None,
            object_consensus=None
            if self.object_consensus == "off"
            else ConsensusConfig(move_agents=self.object_consensus == "agents"),
            seed=self.seed,
        )
