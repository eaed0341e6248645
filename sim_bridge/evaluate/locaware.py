"""A localization-uncertainty-aware sensor model (beyond the paper), as a wrapper of the core.

The paper's step 3 treats every label of an agent as equally reliable. But an agent that is
localized with position standard deviation σ places its whole view σ off on average, so its
claim "this cell is occupied" is reliable in the middle of a perceived object and a coin toss
on its outline, and "this cell is free" is doubtful next to the objects it perceives.

Model: agent k's occupied labels O_k (its perceived boxes and own footprint, at its estimated
pose) are blurred with a Gaussian of σ_k, the 1σ position semi-axis of its particle filter
(``FusionOutput.covariances``; the core's own localization reliability indicator), to
q_k = G_σk * O_k: the probability that the cell really lies inside something k perceives,
given k's pose uncertainty. Each visible cell is then a *soft* measurement, and its log-odds
increment is the likelihood ratio of the mixture

    l_k = log( (q·P(M=1|A=1) + (1−q)·P(M=0|A=1)) / (q·P(M=1|A=0) + (1−q)·P(M=0|A=0)) )

which is the paper's l_occ at q = 1, l_free at q = 0 and 0 (no information) at q = ½.
Invisible cells still contribute exactly 0 (the paper's rule), so cells outside every FoV keep
the prior. The rest of the pipeline (localization, FoV ray casting, tracking, reliability) is
the unchanged ``FusionCore``: ``LocAwareCore.step`` calls it and recomputes only the fused
log-odds from its views. Implemented here, not in ``cp_fusion_server/core``, because it is an
evaluation study; moving it into the core is a small follow-up (a ``sensor_model_mode``).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from cp_fusion_server.core import FusionCore, logodds_to_prob, uncertain_mask
from cp_fusion_server.core.fov import INVISIBLE, VISIBLE_OCCUPIED

__all__ = ["LocAwareCore", "soft_evidence"]


def soft_evidence(labels: np.ndarray, sigma_cells: float, p11: float, p10: float,
                  min_sigma_cells: float = 0.25) -> np.ndarray:
    """Per-cell log-odds increments (float64, labels' shape) of one agent's window."""
    occ = (labels == VISIBLE_OCCUPIED).astype(np.float32)
    if sigma_cells > min_sigma_cells:
        k = int(2 * math.ceil(3 * sigma_cells) + 1)
        q = cv2.GaussianBlur(occ, (k, k), sigmaX=sigma_cells, sigmaY=sigma_cells,
                             borderType=cv2.BORDER_CONSTANT).astype(np.float64)
    else:
        q = occ.astype(np.float64)
    np.clip(q, 0.0, 1.0, out=q)
    num = q * p11 + (1.0 - q) * (1.0 - p11)
    den = q * p10 + (1.0 - q) * (1.0 - p10)
    ev = np.log(num / den)
    ev[labels == INVISIBLE] = 0.0
    return ev


class LocAwareCore(FusionCore):
    """``FusionCore`` whose fusion step uses ``soft_evidence`` (reset tracking only)."""

    def step(self, t_ns, agents):  # noqa: D102 - same contract as FusionCore.step
        out = super().step(t_ns, agents)
        res = self.spec.resolution
        lo = np.zeros(self.spec.shape, dtype=np.float64)
        for i, v in enumerate(out.views):
            if v.labels.size == 0:
                continue
            cov = out.covariances[i][:2, :2]
            sigma = float(math.sqrt(max(np.linalg.eigvalsh(cov).max(), 0.0)))
            m = self.model_for(v.station_id)
            lo[v.window] += soft_evidence(v.labels, sigma / res, m.p_m1_given_a1, m.p_m1_given_a0)
        out.logodds = lo
        out.probability = logodds_to_prob(lo)
        out.uncertain = uncertain_mask(lo, self.config.uncertainty_band)
        return out
