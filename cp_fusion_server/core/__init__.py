"""Pure-numpy fusion core (paper §III): arrays in, arrays out, no I/O, deterministic under a seed.

Import the public API from here: ``from cp_fusion_server.core import FusionCore, FusionConfig``.
"""

from cp_schemas.geometry.boxes import box_cells, box_corners, rasterize_boxes
from cp_schemas.geometry.grid import GridSpec

from .bayes import (
    SensorModel,
    count_labels,
    fuse_logodds,
    fused_from_counts,
    logodds_from_counts,
    logodds_to_prob,
    prob_to_logodds,
    uncertain_mask,
)
from .fov import INVISIBLE, VISIBLE_FREE, VISIBLE_OCCUPIED, AgentView, Sensor, compute_view
from .localization import ParticleFilterBank, PFParams, PoseEstimate, systematic_resample_rows
from .pipeline import OBJECT_COLUMNS, AgentInput, FusionConfig, FusionCore, FusionOutput, FusionParams
from .reliability import ReliabilityReport, assess
from .tracking import Tracker, velocity_cells

__all__ = [
    "GridSpec",
    "SensorModel",
    "count_labels",
    "fuse_logodds",
    "fused_from_counts",
    "logodds_from_counts",
    "logodds_to_prob",
    "prob_to_logodds",
    "box_cells",
    "box_corners",
    "rasterize_boxes",
    "INVISIBLE",
    "VISIBLE_FREE",
    "VISIBLE_OCCUPIED",
    "AgentView",
    "Sensor",
    "compute_view",
    "ParticleFilterBank",
    "PFParams",
    "PoseEstimate",
    "systematic_resample_rows",
    "OBJECT_COLUMNS",
    "AgentInput",
    "FusionConfig",
    "FusionParams",
    "FusionCore",
    "FusionOutput",
    "ReliabilityReport",
    "assess",
    "uncertain_mask",
    "Tracker",
    "velocity_cells",
]
