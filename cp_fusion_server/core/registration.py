"""Optional stage after the FoV: uncertainty-bounded grid registration of each agent's view.

Each agent's label window is translated (whole cells) to agree best with the evidence of the
*other* agents (its occupied cells on their summed log-odds, clipped to ±``clip``; its free
cells kept off their occupied claims), searching only within ±2σ of the agent's position
uncertainty (σ = max(reported std, filter σ), at most ``max_shift_m``): a well-localized agent
is never moved, and one whose view overlaps nobody's stays where its filter put it. Several
rounds, since the reference improves as the others are registered. Unlike clustering
detections (the paper's §III-B objection), registration needs no association and no vehicle
count: it matches grids. It runs before the reliability checks, so the reports describe the
views that are fused.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cp_schemas.geometry.grid import GridSpec

from .bayes import SensorModel, fuse_logodds
from .fov import INVISIBLE, VISIBLE_FREE, VISIBLE_OCCUPIED, AgentView

__all__ = ["RegistrationConfig", "register_views", "shift_view", "best_shift"]


class RegistrationConfig(BaseModel):
    """Settings of the registration stage (``FusionConfig.registration``; None: off)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    max_shift_m: float = Field(3.0, gt=0, description="largest translation searched")
    rounds: int = Field(2, ge=1, le=5)
    clip: float = Field(3.0, gt=0, description="|log-odds| bound of the others' evidence")
    min_gain: float = Field(5.0, ge=0, description="score gain over no shift needed to move a view")
    free_weight: float = Field(0.5, ge=0, description="penalty weight of own free cells on others' occupied")


def shift_view(v: AgentView, dr: int, dc: int, spec: GridSpec) -> AgentView:
    """The view translated by (dr, dc) cells, its window clipped to the grid."""
    h, w = v.labels.shape
    r0, c0 = v.r0 + dr, v.c0 + dc
    rr0, cc0 = max(r0, 0), max(c0, 0)
    rr1, cc1 = min(r0 + h, spec.height), min(c0 + w, spec.width)
    if rr1 <= rr0 or cc1 <= cc0:
        lab = np.zeros((0, 0), dtype=np.uint8)
        rr0 = cc0 = 0
    else:
        lab = v.labels[rr0 - r0 : rr1 - r0, cc0 - c0 : cc1 - c0]
    orow, ocol = v.occ_rows + dr, v.occ_cols + dc
    ok = (orow >= rr0) & (orow < rr0 + lab.shape[0]) & (ocol >= cc0) & (ocol < cc0 + lab.shape[1])
    erow, ecol = v.ego_rows + dr, v.ego_cols + dc
    eok = spec.inside(erow, ecol)
    return replace(
        v, r0=rr0, c0=cc0, labels=lab, occ_rows=orow[ok], occ_cols=ocol[ok], ego_rows=erow[eok], ego_cols=ecol[eok]
    )


def _binary_evidence(v: AgentView, m: SensorModel) -> np.ndarray:
    lab = v.labels
    return np.where(lab == VISIBLE_OCCUPIED, m.l_occ, np.where(lab == INVISIBLE, 0.0, m.l_free)).astype(np.float32)


def best_shift(
    labels: np.ndarray, others: np.ndarray, s: int, min_gain: float, free_weight: float = 0.5
) -> tuple[int, int]:
    """Shift (dr, dc) in [-s, s]² maximising Σ O(x − d)·others(x) − w·Σ F(x − d)·max(others(x), 0)
    (``others``: the window padded by s). Free-on-free agreement is not rewarded (it would pull
    views toward more FoV overlap, not toward aligned objects). (0, 0) unless the best beats
    the unshifted score by ``min_gain`` (flat or ambiguous scores keep the filter's pose)."""
    occ = (labels == VISIBLE_OCCUPIED).astype(np.float32)
    if not occ.any():
        return 0, 0
    score = cv2.matchTemplate(others, occ, cv2.TM_CCORR)
    if free_weight > 0:
        free = (labels == VISIBLE_FREE).astype(np.float32)
        score -= free_weight * cv2.matchTemplate(np.maximum(others, 0), free, cv2.TM_CCORR)
    r, c = np.unravel_index(int(np.argmax(score)), score.shape)
    if float(score[r, c]) - float(score[s, s]) <= min_gain:
        return 0, 0
    return int(r) - s, int(c) - s


def _padded_others(
    total: np.ndarray, cur: AgentView, base: AgentView, model: SensorModel, s: int, clip: float
) -> np.ndarray:
    """The others' evidence (total minus this agent's current share) round ``base``'s window ± s."""
    spec_h, spec_w = total.shape
    others = total.copy()
    if cur.labels.size:
        others[cur.window] -= _binary_evidence(cur, model)
    h, w = base.labels.shape
    pad = np.zeros((h + 2 * s, w + 2 * s), dtype=np.float32)
    r0, c0 = base.r0 - s, base.c0 - s
    gr0, gc0 = max(r0, 0), max(c0, 0)
    gr1, gc1 = min(r0 + h + 2 * s, spec_h), min(c0 + w + 2 * s, spec_w)
    pad[gr0 - r0 : gr1 - r0, gc0 - c0 : gc1 - c0] = others[gr0:gr1, gc0:gc1]
    np.clip(pad, -clip, clip, out=pad)
    return pad


def register_views(
    spec: GridSpec, views: list[AgentView], models: list[SensorModel], sigmas_m: list[float], cfg: RegistrationConfig
) -> tuple[list[AgentView], list[tuple[int, int]]]:
    """Registered views and each agent's shift (rows, cols) from its filter's placement."""
    shifts = [(0, 0)] * len(views)
    if len(views) < 2:
        return list(views), shifts
    res = spec.resolution
    radius = [int(min(math.floor(2 * s / res), math.floor(cfg.max_shift_m / res))) for s in sigmas_m]
    cur = list(views)
    for _ in range(cfg.rounds):
        total = fuse_logodds(spec, cur, models).astype(np.float32)
        new = []
        for i, v in enumerate(views):
            s = radius[i]
            if s < 1 or v.labels.size == 0:
                new.append(cur[i])
                continue
            pad = _padded_others(total, cur[i], v, models[i], s, cfg.clip)
            dr, dc = best_shift(v.labels, pad, s, cfg.min_gain, cfg.free_weight)
            shifts[i] = (dr, dc)
            new.append(shift_view(v, dr, dc, spec) if (dr or dc) else v)
        cur = new
    return cur, shifts
