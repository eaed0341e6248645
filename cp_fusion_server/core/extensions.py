"""Beyond the paper (its own future work), both off by default.

* Latency compensation: a CPM describes the world at its generation time; moving the objects
  (and the ego pose) forward by their velocities to the fusion time makes a 200 ms old message
  land where the objects are now (constant-velocity assumption).
* Trust weighting: an agent's sensor model is softened toward 0.5 by its reliability indicators,
  so an agent that contradicts itself or the others moves the grid less.
  w = w_loc · w_cons, with w_loc = min(1, threshold / σ_pos) and
  w_cons = exp(−(outvoted + ½·tied + self-contradiction cells) / scale), scale in cells
  (the pipeline derives it from an area, ``trust_scale_m2``, so it does not depend on the resolution). One-vs-one ties cannot
  say who is wrong, so they count half; being outvoted (more agents disagree than agree) counts
  fully.
"""

from __future__ import annotations

import math

import numpy as np

from .localization import wrap_angle
from .reliability import ReliabilityReport

__all__ = ["compensate_objects", "compensate_pose", "rigid_move", "trust_weight"]


def compensate_objects(objects: np.ndarray, age_s: float | np.ndarray) -> np.ndarray:
    """Objects ``(n, 8)`` [x, y, vx, vy, yaw, l, w, conf] moved forward by ``age_s`` seconds
    (one value, or one per object)."""
    o = np.array(objects, dtype=np.float64).reshape(-1, 8)
    o[:, 0] += o[:, 2] * age_s
    o[:, 1] += o[:, 3] * age_s
    return o


def compensate_pose(pose: np.ndarray, vx: float, vy: float, yaw_rate: float, age_s: float) -> np.ndarray:
    """Ego pose (x, y, yaw) moved forward by ``age_s`` seconds at constant velocity and yaw rate."""
    x, y, yaw = (float(a) for a in pose)
    return np.array([x + vx * age_s, y + vy * age_s, yaw + yaw_rate * age_s])


def trust_weight(report: ReliabilityReport, scale_cells: float = 50.0) -> float:
    """Trust in [0, 1] from the report (see module docstring)."""
    w_loc = 1.0 if report.pos_sigma <= report.cov_threshold else report.cov_threshold / max(report.pos_sigma, 1e-12)
    bad = report.outvoted_cells + 0.5 * report.tied_cells + report.self_contradiction_cells
    w_cons = math.exp(-bad / max(scale_cells, 1e-9))
    return float(min(1.0, max(0.0, w_loc * w_cons)))


def rigid_move(obj: np.ndarray, reported: np.ndarray, estimated: np.ndarray) -> np.ndarray:
    """Apply each object's agent pose correction (reported -> estimated), velocities too.

    ``reported`` and ``estimated`` are (n, 3) poses, one row per object (its agent's)."""
    dyaw = wrap_angle(estimated[:, 2] - reported[:, 2])
    c, s = np.cos(dyaw), np.sin(dyaw)
    o = obj.copy()
    dx = obj[:, 0] - reported[:, 0]
    dy = obj[:, 1] - reported[:, 1]
    o[:, 0] = estimated[:, 0] + c * dx - s * dy
    o[:, 1] = estimated[:, 1] + s * dx + c * dy
    o[:, 2] = c * obj[:, 2] - s * obj[:, 3]
    o[:, 3] = s * obj[:, 2] + c * obj[:, 3]
    o[:, 4] = obj[:, 4] + dyaw
    return o
