"""The core's configuration: ``FusionParams`` (everything that decides the output but the
grid; cp-fusion's ``fusion`` section) and ``FusionConfig`` (the same on a grid)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from cp_schemas.geometry.grid import GridSpec

from .bayes import SensorModel
from .coloc import CoopLocConfig
from .consensus import ConsensusConfig
from .evidence import EvidenceModel, SoftEvidence
from .localization import PFParams
from .registration import RegistrationConfig
from .screening import ScreeningConfig

__all__ = ["FusionConfig", "FusionParams"]


class FusionParams(BaseModel):
    """Everything that decides the core's output (with the inputs) but the grid: the ``fusion``
    section of ``cp-fusion``'s configuration tree, by the same names.

    The defaults are the shipped, evaluated configuration (docs/evaluation.md, "The shipped
    default": the sensor model measured on a calibration run, the centre motion model, 1024
    particles with the optimal heading proposal and 0.15 m/sqrt(s) process noise, soft evidence,
    box consensus moving the agents, latency compensation). The paper's method is the preset
    ``paper`` (``cp_fusion_server/presets/paper.toml``). An optional stage (registration,
    cooperative localization, object consensus, screening) is None when off; ``true`` / ``false``
    switch it on with its defaults / off.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    tracking_mode: Literal["reset", "predict"] = Field(
        "reset", description="reset: prior 0.5 every step (the paper); predict: BOF-style motion + decay"
    )
    tracking_tau_s: float = Field(1.0, gt=0, description="predict mode: decay time constant toward 0.5")
    tracking_clamp: float = Field(8.0, gt=0, description="predict mode: |log-odds| bound of the carried state")
    sensor_model: SensorModel = Field(
        SensorModel(p_m1_given_a1=0.904, p_m1_given_a0=0.0056),
        description="forward sensor model of every agent (default: measured on a calibration run, roundabout, "
        "seed 1042, 30 m sensors)",
    )
    sensor_models: dict[int, SensorModel] = Field(default_factory=dict, description="per station_id overrides")
    dilation_margin: float = Field(0.0, ge=0, le=5.0, description="metres added round perceived boxes")
    uncertainty_band: float = Field(0.1, ge=0, le=0.5, description="|p - 0.5| < band is uncertain")
    cov_threshold: float = Field(0.5, gt=0, description="max 1-sigma position semi-axis (m) to be reliable")
    latency_compensation: bool = Field(
        True,
        description="move objects and poses forward to fusion time by their age (CPMs are always older than "
        "it: link delay plus the period's phase)",
    )
    trust_weighting: bool = Field(False, description="soften contradicting agents' evidence (not with screening)")
    trust_scale_m2: float = Field(2.0, gt=0, description="conflict area (m^2) that divides trust by e")
    ego_footprint_occupied: bool = Field(
        True, description="an agent's own footprint is occupied in its labels (check 2.1 needs it)"
    )
    objects_follow_pose_correction: bool = Field(
        True, description="move an agent's objects rigidly with its pose correction (reported -> estimated)"
    )
    min_existence_conf: float = Field(
        0.0, ge=0, le=1, description="objects below this existence confidence are left out"
    )
    particles: PFParams = Field(default_factory=PFParams, description="step 1's particle filters")
    evidence: EvidenceModel = Field(
        default_factory=SoftEvidence,
        description="step 3's evidence model: binary (the paper's l_occ/l_free), soft (occupied labels blurred by "
        "the agent's localization sigma), calibrated (measured likelihoods: table FILE from cp-eval --calibrate)",
    )
    registration: RegistrationConfig | None = Field(
        None, description="register each agent's view to the others' within its localization uncertainty"
    )
    cooperative_localization: CoopLocConfig | None = Field(
        None, description="fuse each agent's report with the other agents' detections of it before localizing"
    )
    object_consensus: ConsensusConfig | None = Field(
        ConsensusConfig(move_agents=True),
        description="cross-agent box consensus: several agents' boxes of one vehicle move to their "
        "inverse-variance weighted centre",
    )
    screening: ScreeningConfig | None = Field(
        None,
        description="misbehaviour screening: a detected liar's evidence is removed from the grid (not with "
        "trust_weighting)",
    )
    bin_scale: float = Field(1.0, gt=0, description="angle bins per cell of arc at full range")
    seed: int = Field(0, description="seed of the particle filters")

    @field_validator("registration", "cooperative_localization", "object_consensus", "screening", mode="before")
    @classmethod
    def _switch(cls, value: object) -> object:
        """``true``: the stage on with its defaults; ``false``: off (TOML has no null)."""
        if value is True:
            return {}
        if value is False:
            return None
        return value


class FusionConfig(FusionParams):
    """``FusionParams`` on a grid: what ``FusionCore`` runs."""

    grid: GridSpec
