"""Counting for the ``calibrated`` evidence model: (bin, truth) over the cells agents label.

A calibration run fuses simulated agents with the configuration to be calibrated (same
localization, same registration, ``evidence="binary"``: the bins do not depend on the evidence
model) and, for each output, counts every labelled cell inside ``mask`` by its bin
(``evidence.soft_bins`` with the σ the fusion step used) and by whether it is truly occupied.
One row per calibration noise level. The result is an ``EvidenceTable``; the simulation, the
truth and the file it is written to stay with the caller (``cp-eval --calibrate``).
"""

from __future__ import annotations

import numpy as np

from .evidence import EvidenceTable, soft_bins
from .pipeline import FusionOutput

__all__ = ["BinCounter"]


class BinCounter:
    """Accumulates calibration counts, one row per noise level in ``sigmas_m``."""

    def __init__(self, sigmas_m: list[float], q_bins: int = 10) -> None:
        self.sigmas_m = [float(s) for s in sigmas_m]
        self.q_bins = q_bins
        self.n_occ = np.zeros((len(self.sigmas_m), 2 * q_bins), dtype=np.int64)
        self.n_free = np.zeros_like(self.n_occ)

    def add(self, row: int, out: FusionOutput, truth: np.ndarray, mask: np.ndarray) -> None:
        """Count one fusion output's labelled cells (``truth``, ``mask``: bool, the full grid)."""
        nb = 2 * self.q_bins
        for v, sigma in zip(out.views, out.evidence_sigma_cells):
            if v.labels.size == 0:
                continue
            b = soft_bins(v.labels, sigma, self.q_bins)
            sel = (b >= 0) & mask[v.window]
            t = truth[v.window]
            self.n_occ[row] += np.bincount(b[sel & t], minlength=nb)
            self.n_free[row] += np.bincount(b[sel & ~t], minlength=nb)

    def table(self, source: dict[str, str | float | int | list[float]]) -> EvidenceTable:
        """The counts as an ``EvidenceTable`` stating ``source`` (map, seed, settings)."""
        return EvidenceTable(
            q_bins=self.q_bins,
            sigmas_m=self.sigmas_m,
            n_occ=self.n_occ.tolist(),
            n_free=self.n_free.tolist(),
            source=source,
        )
