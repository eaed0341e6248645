"""Optional stage before localization: cooperative localization from the others' detections.

Agent j perceives agent k as an object placed through j's own pose, so j's error is
independent of k's: the detection nearest to k's position estimate (gated at
``gate_sigma``·√(σk² + σj² + σobj²), re-gated around the fused estimate on later passes) is a
second measurement of k with std √(σj² + σobj²). Inverse-variance weighting gives the fused
position and its std; k's objects move with it (they were placed through k's pose). No
clustering and no vehicle count: one gated nearest neighbour per (observer, agent), all pairs
at once in numpy.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .inputs import AgentInput

__all__ = ["CoopLocConfig", "cooperative_fix"]

MIN_STD_M = 0.05


class CoopLocConfig(BaseModel):
    """Settings of the cooperative localization stage (``FusionConfig.cooperative_localization``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    gate_sigma: float = Field(3.0, gt=0)
    object_std_m: float = Field(0.3, ge=0, description="std of a perceived object's position")
    passes: int = Field(2, ge=1, le=5)


def _nearest_detections(
    agents: list[AgentInput],
    fx: np.ndarray,
    fy: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per (agent k, observer j): distance, x, y of j's detection nearest k's estimate (inf: none)."""
    n = len(agents)
    d = np.full((n, n), np.inf)
    ox = np.zeros((n, n))
    oy = np.zeros((n, n))
    for j, a in enumerate(agents):
        o = np.asarray(a.objects, dtype=np.float64).reshape(-1, 8)
        if len(o) == 0:
            continue
        dist = np.hypot(o[None, :, 0] - fx[:, None], o[None, :, 1] - fy[:, None])  # (k, objects)
        i = np.argmin(dist, axis=1)
        d[:, j] = dist[np.arange(n), i]
        ox[:, j], oy[:, j] = o[i, 0], o[i, 1]
    np.fill_diagonal(d, np.inf)
    return d, ox, oy


def cooperative_fix(agents: list[AgentInput], cfg: CoopLocConfig) -> list[AgentInput]:
    """Each agent's position report fused with the other agents' detections of it."""
    if len(agents) < 2:
        return list(agents)
    x = np.array([float(a.x) for a in agents])
    y = np.array([float(a.y) for a in agents])
    sk = np.maximum(np.array([float(a.pos_std) for a in agents]), MIN_STD_M)
    sj2 = sk**2 + cfg.object_std_m**2  # observer j's detection variance, indexed by j
    fx, fy, fs = x.copy(), y.copy(), sk.copy()
    for _ in range(cfg.passes):
        d, ox, oy = _nearest_detections(agents, fx, fy)
        use = d <= cfg.gate_sigma * np.sqrt(fs[:, None] ** 2 + sj2[None, :])
        wj = np.where(use, 1.0 / sj2[None, :], 0.0)
        sw = 1.0 / sk**2 + wj.sum(axis=1)
        fx = (x / sk**2 + (wj * ox).sum(axis=1)) / sw
        fy = (y / sk**2 + (wj * oy).sum(axis=1)) / sw
        fs = 1.0 / np.sqrt(sw)
    out = []
    for i, a in enumerate(agents):
        objs = np.array(a.objects, dtype=np.float64).reshape(-1, 8)
        objs[:, 0] += fx[i] - x[i]
        objs[:, 1] += fy[i] - y[i]
        out.append(replace(a, x=float(fx[i]), y=float(fy[i]), pos_std=float(min(fs[i], sk[i])), objects=objs))
    return out
