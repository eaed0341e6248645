"""Step 3's evidence models: what one agent's labels add to a cell's log-odds.

The paper treats every label of an agent as equally reliable (``binary``: l_occ for a cell
labelled occupied, l_free for one labelled free, 0 for an invisible one). With localization
noise an agent places its whole view σ off, so its claim "occupied" is reliable in the middle
of a perceived box and a coin toss on its outline. Two models use the agent's own position
uncertainty σ (its particle filter's 1σ semi-axis):

* ``soft``: the occupied labels O are blurred with a Gaussian of ``sigma_scale``·σ to
  q = G * O (the probability that the cell lies inside something the agent perceives), and
  the cell adds the log-likelihood ratio of the mixture
  log((q·P(M=1|A=1) + (1−q)·P(M=0|A=1)) / (q·P(M=1|A=0) + (1−q)·P(M=0|A=0))),
  which is l_occ at q = 1, l_free at q = 0 and 0 at q = ½.
* ``calibrated``: each labelled cell falls in a bin (label free/occupied × q in ``q_bins``
  equal bins, q with the full σ), and adds the *measured* log-likelihood ratio of its bin from
  an ``EvidenceTable`` (counts made on a separate simulated run, ``core.calibration``). The
  table has one row per calibration noise level; an agent uses the row nearest its reported
  position std. ``free="pooled"`` gives every free label the ratio of the free label as a whole
  (a binary free measurement: free halos round a box, counted once per observer, would
  otherwise add up across agents that see the same car). ``occupied_prior`` adds the measured
  log-odds of occupancy among labelled cells to every cell of the joint FoV, so p > ½ is the
  Bayes decision with the real base rate instead of the paper's ½.

Invisible cells add exactly 0 in every model (the paper's rule). All three are one typed union
(``EvidenceModel``, discriminated by ``kind``), part of ``FusionConfig``.
"""

from __future__ import annotations

import hashlib
import json
import math
from functools import lru_cache
from typing import Annotated, Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .fov import INVISIBLE, VISIBLE_FREE, VISIBLE_OCCUPIED

__all__ = [
    "TABLE_FORMAT",
    "EvidenceTable",
    "BinaryEvidence",
    "SoftEvidence",
    "CalibratedEvidence",
    "EvidenceModel",
    "occupied_blur",
    "soft_evidence",
    "soft_bins",
    "log_ratio_table",
]

TABLE_FORMAT = "cp-hybrid/evidence-table/1"
#: a σ below this (in cells) is no blur at all
MIN_SIGMA_CELLS = 0.25


class EvidenceTable(BaseModel):
    """Calibration counts of the ``calibrated`` model, per (noise row, bin), and their origin.

    Counts (integers), not ratios, are stored: the ratios follow from them exactly, and the
    counts say how much data each bin rests on. ``sha256`` covers every other field; a table
    whose hash does not match its content is refused (a hand-edited table is a different one).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    format: Literal["cp-hybrid/evidence-table/1"] = "cp-hybrid/evidence-table/1"
    q_bins: int = Field(10, ge=1, le=100)
    sigmas_m: list[float] = Field(min_length=1, description="reported position std of each row, ascending")
    n_occ: list[list[int]] = Field(description="per row, per bin: labelled cells truly occupied")
    n_free: list[list[int]] = Field(description="per row, per bin: labelled cells truly free")
    source: dict[str, str | float | int | list[float]] = Field(
        default_factory=dict, description="how it was made: map, seed, duration, sensor, core settings"
    )
    sha256: str = ""

    @model_validator(mode="after")
    def _consistent(self) -> EvidenceTable:
        rows, bins = len(self.sigmas_m), 2 * self.q_bins
        if any(b <= a for a, b in zip(self.sigmas_m, self.sigmas_m[1:])):
            raise ValueError("sigmas_m must be strictly ascending")
        for name in ("n_occ", "n_free"):
            arr = getattr(self, name)
            if len(arr) != rows or any(len(r) != bins for r in arr) or any(x < 0 for r in arr for x in r):
                raise ValueError(f"{name} must be {rows} rows of {bins} non-negative counts")
        digest = self.content_hash()
        if self.sha256 and self.sha256 != digest:
            raise ValueError(f"evidence table hash mismatch: states {self.sha256[:12]}…, content is {digest[:12]}…")
        object.__setattr__(self, "sha256", digest)
        return self

    def content_hash(self) -> str:
        body = self.model_dump(mode="json", exclude={"sha256"})
        return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()

    def row_for(self, pos_std_m: float) -> int:
        """Row whose calibration noise is nearest ``pos_std_m`` (ties: the lower one)."""
        s = np.asarray(self.sigmas_m)
        return int(np.argmin(np.abs(s - float(pos_std_m))))


class BinaryEvidence(BaseModel):
    """The paper's model: l_occ / l_free / 0 from the agent's ``SensorModel``."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["binary"] = "binary"


class SoftEvidence(BaseModel):
    """Occupied labels blurred by ``sigma_scale`` × the agent's filter σ (mixture likelihood)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["soft"] = "soft"
    sigma_scale: float = Field(
        0.5, ge=0.0, le=4.0, description="soft evidence: multiplies the filter's sigma before blurring"
    )


class CalibratedEvidence(BaseModel):
    """Measured per-bin log-likelihood ratios (``EvidenceTable``) + optional occupancy prior."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    kind: Literal["calibrated"] = "calibrated"
    table: EvidenceTable = Field(
        description="calibrated evidence: the table FILE cp-eval --calibrate wrote (its hash goes into the config)",
        json_schema_extra={"cli_file": True},
    )
    free: Literal["pooled", "graded"] = Field(
        "pooled", description="calibrated evidence: free labels as one bin (pooled) or graded by distance to claims"
    )
    occupied_prior: bool = Field(
        True, description="calibrated evidence: add the table's measured occupancy prior inside the joint FoV"
    )


EvidenceModel = Annotated[BinaryEvidence | SoftEvidence | CalibratedEvidence, Field(discriminator="kind")]


def occupied_blur(labels: np.ndarray, sigma_cells: float) -> np.ndarray:
    """q = G_σ * [label == occupied], float32, clipped to [0, 1] (no blur below ¼ cell)."""
    occ: np.ndarray = (labels == VISIBLE_OCCUPIED).astype(np.float32)
    if sigma_cells <= MIN_SIGMA_CELLS:
        return occ
    k = int(2 * math.ceil(3 * sigma_cells) + 1)
    q = cv2.GaussianBlur(occ, (k, k), sigmaX=sigma_cells, sigmaY=sigma_cells, borderType=cv2.BORDER_CONSTANT)
    out: np.ndarray = np.clip(q, 0.0, 1.0)
    return out


def soft_increment(q: np.ndarray, p11: float, p10: float) -> np.ndarray:
    """The mixture log-likelihood ratio of occupancy weights ``q`` (float64)."""
    out: np.ndarray = np.log((q * p11 + (1.0 - q) * (1.0 - p11)) / (q * p10 + (1.0 - q) * (1.0 - p10)))
    return out


@lru_cache(maxsize=64)
def _unblurred_table(p11: float, p10: float) -> np.ndarray:
    """256-entry label -> increment table when nothing is blurred (q is 0 or 1): the same
    float64 expression, evaluated on q = 0 and 1 (in a vector as long as a SIMD pass, so the
    values are those an element of a whole window gets)."""
    q = np.repeat(np.array([0.0, 1.0]), 64)
    ev = soft_increment(q, p11, p10)
    table = np.zeros(256, dtype=np.float64)
    table[VISIBLE_FREE] = ev[0]
    table[VISIBLE_OCCUPIED] = ev[-1]
    table.setflags(write=False)
    return table


def soft_evidence(labels: np.ndarray, sigma_cells: float, p11: float, p10: float) -> np.ndarray:
    """``soft`` increments (float64, the window's shape) of one agent's labels.

    Below ``MIN_SIGMA_CELLS`` nothing is blurred, so every cell takes one of three values: one
    ``cv2.LUT`` pass (bit-identical to the expression per cell, ~100x faster)."""
    if sigma_cells <= MIN_SIGMA_CELLS and labels.dtype == np.uint8 and labels.size:
        lut: np.ndarray = cv2.LUT(np.ascontiguousarray(labels), _unblurred_table(float(p11), float(p10)))
        return lut
    q = occupied_blur(labels, sigma_cells).astype(np.float64)
    ev = soft_increment(q, p11, p10)
    ev[labels == INVISIBLE] = 0.0
    return ev


def soft_bins(labels: np.ndarray, sigma_cells: float, q_bins: int) -> np.ndarray:
    """Bin of every cell of one agent's window (int16; −1 invisible): label·q_bins + ⌊q·q_bins⌋."""
    q = occupied_blur(labels, sigma_cells)
    qb = np.minimum((q * q_bins).astype(np.int16), q_bins - 1)
    b = qb + np.int16(q_bins) * (labels == VISIBLE_OCCUPIED)
    b[labels == INVISIBLE] = -1
    out: np.ndarray = b.astype(np.int16)
    return out


def log_ratio_table(n_occ: np.ndarray, n_free: np.ndarray, q_bins: int, pooled_free: bool) -> np.ndarray:
    """Per-bin log P(bin | A=1) / P(bin | A=0) from counts (Laplace +1 per bin, so an empty bin
    carries almost no information). ``pooled_free``: every free bin gets the free label's ratio."""
    n1 = np.asarray(n_occ, dtype=np.float64) + 1.0
    n0 = np.asarray(n_free, dtype=np.float64) + 1.0
    t: np.ndarray = np.log(n1 / n1.sum()) - np.log(n0 / n0.sum())
    if pooled_free:
        t[:q_bins] = math.log(n1[:q_bins].sum() / n1.sum()) - math.log(n0[:q_bins].sum() / n0.sum())
    return t


def calibrated_rows(ev: CalibratedEvidence) -> tuple[np.ndarray, np.ndarray]:
    """(R, 2·q_bins) log-ratio tables and (R,) occupancy prior log-odds, one row per noise level."""
    t = ev.table
    tabs = np.array(
        [log_ratio_table(np.array(o), np.array(f), t.q_bins, ev.free == "pooled") for o, f in zip(t.n_occ, t.n_free)]
    )
    priors = np.array([math.log(max(sum(o), 1) / max(sum(f), 1)) for o, f in zip(t.n_occ, t.n_free)])
    return tabs, priors
