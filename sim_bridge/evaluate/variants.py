"""Variant names -> ``FusionConfig``: every evaluated variant is a live ``cp-fusion`` option
(plus, for the latency and misbehaviour studies, how the offline inputs are made). A variant's
settings apply over the paper preset (``cp-fusion --preset paper``): ``baseline`` is the preset
itself, ``live`` the shipped defaults (``FusionConfig``'s)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from cp_fusion_server.core import FusionConfig, FusionParams, SensorModel
from cp_fusion_server.core.coloc import CoopLocConfig
from cp_fusion_server.core.consensus import ConsensusConfig
from cp_fusion_server.core.evidence import CalibratedEvidence, EvidenceTable, SoftEvidence
from cp_fusion_server.core.registration import RegistrationConfig
from cp_fusion_server.core.screening import ScreeningConfig
from cp_fusion_server.presets import paper_config
from cp_schemas.config_tree import merge

from .world import EvalParams, World

__all__ = ["VARIANTS", "STUDY", "Variant", "variant_setup", "base_overrides", "calibration_key", "fusion_config"]

VARIANTS = {
    "baseline": "the paper's method (reset tracking, binary labels)",
    "predict": "BOF-style predict tracking (tau 1 s)",
    "delay100": "CPMs 100 ms old, no compensation",
    "delay100+comp": "CPMs 100 ms old, latency compensation",
    "delay200": "CPMs 200 ms old, no compensation",
    "delay200+comp": "CPMs 200 ms old, latency compensation",
    "delay300": "CPMs 300 ms old, no compensation",
    "delay300+comp": "CPMs 300 ms old, latency compensation",
    "misbehave": "one agent of six reports a biased position, baseline fusion",
    "misbehave+trust": "same inputs, trust weighting",
    "locaware": "localization-uncertainty-aware soft evidence (--fusion.evidence.kind soft)",
    "register": "uncertainty-bounded grid registration of each agent to the others, then binary evidence",
    "coloc": "cooperative localization: each agent's report fused with the others' detections of it",
    "coloc+locaware": "cooperative localization, then the soft-evidence sensor model",
    "predict+locaware": "predict tracking with the soft-evidence sensor model",
    "pfmatch": "particle-filter kinematics matched to the simulator (--fusion.particles.motion-model centre)",
    "pfmatch+locaware": "matched particle-filter kinematics + the soft-evidence sensor model",
    "pfmatch+coloc+locaware": "matched kinematics + cooperative localization + soft evidence",
    "pfmatch+register": "matched kinematics + grid registration",
    "pfmatch+register+locaware": "matched kinematics + grid registration + soft evidence (residual ½ cell)",
    "calsoft": "soft evidence with a calibrated (label, full-σ blur) sensor model",
    "pfmatch+calsoft": "matched kinematics + the calibrated soft-evidence sensor model",
    "pfmatch+calsoft+prior": "matched kinematics + calibrated soft evidence + the measured occupancy prior",
    "pfmatch+calocc": "matched kinematics + calibrated graded occupied claims, binary free labels",
    "pfmatch+calocc+prior": "pfmatch+calocc + the measured occupancy prior",
    "live": "the shipped cp-fusion default configuration (FusionConfig's defaults), sensor model included",
    "live+consensus": "the shipped default + cross-agent box consensus (--no-fusion.object-consensus.move-agents)",
    "live+consensus+move": "the shipped default + box consensus moving the agents too (the default's own consensus)",
    "live+pf1024": "the shipped default with 1024 particles per agent (--fusion.particles.count 1024)",
    "live+consensus+pf1024": "box consensus and 1024 particles per agent",
    "live+consensus+move+pf1024": "box consensus moving the agents too, and 1024 particles per agent",
    "live-consensus-pf256": "an earlier default: the shipped one without box consensus, 256 particles",
    "live+prioryaw+q0.3": "the previous default's filter: bootstrap headings, 0.3 m/√s process noise",
    "live+q0.3": "the shipped default with 0.3 m/√s process noise (--fusion.particles.process-std-xy 0.3)",
    "live+q0.2": "the shipped default with 0.2 m/√s process noise (--fusion.particles.process-std-xy 0.2)",
    "live+q0.1": "the shipped default with 0.1 m/√s process noise (--fusion.particles.process-std-xy 0.1)",
    "live+prioryaw": "the shipped default with bootstrap headings (--fusion.particles.yaw-proposal prior)",
    "live+screening": "the shipped default with misbehaviour screening (cp-fusion --fusion.screening)",
    "live-screening": "the shipped default without misbehaviour screening (cp-fusion --no-fusion.screening)",
    "live+trust": "the shipped default with trust weighting instead of screening (cp-fusion --fusion.trust-weighting "
    "--no-fusion.screening)",
}


STUDY = (
    "predict",
    "delay100",
    "delay100+comp",
    "delay200",
    "delay200+comp",
    "delay300",
    "delay300+comp",
    "misbehave",
    "misbehave+trust",
    "locaware",
    "register",
    "coloc",
    "pfmatch",
    "pfmatch+locaware",
    "pfmatch+calocc+prior",
)


@dataclass(frozen=True)
class Variant:
    """What a variant name means: core settings (``FusionConfig`` fields; the calibrated
    evidence model as ``calibrated``: its ``free`` / ``occupied_prior`` options, the table
    comes from the calibration job), CPM age and misbehaving inputs."""

    overrides: dict = field(default_factory=dict)
    delay_ms: int = 0
    misbehave: bool = False
    calibrated: dict | None = None


_CENTRE = {"particles": {"motion_model": "centre"}}


_SOFT = {"evidence": SoftEvidence()}


_REG = {"registration": RegistrationConfig()}


_COLOC = {"cooperative_localization": CoopLocConfig()}


def variant_setup(variant: str) -> Variant:
    """The variant's meaning; every one is a ``FusionConfig`` (a live ``cp-fusion`` option)."""
    fixed = {
        "baseline": Variant(),
        "predict": Variant({"tracking_mode": "predict"}),
        "misbehave": Variant(misbehave=True),
        "misbehave+trust": Variant({"trust_weighting": True}, misbehave=True),
        "locaware": Variant(_SOFT),
        "register": Variant(_REG),
        "coloc": Variant(_COLOC),
        "coloc+locaware": Variant({**_COLOC, **_SOFT}),
        "predict+locaware": Variant({"tracking_mode": "predict", **_SOFT}),
        "pfmatch": Variant(_CENTRE),
        "pfmatch+locaware": Variant({**_CENTRE, **_SOFT}),
        "pfmatch+coloc+locaware": Variant({**_CENTRE, **_COLOC, **_SOFT}),
        "pfmatch+register": Variant({**_CENTRE, **_REG}),
        "pfmatch+register+locaware": Variant({**_CENTRE, **_REG, **_SOFT}),
        "calsoft": Variant(calibrated={"free": "graded", "occupied_prior": False}),
        "pfmatch+calsoft": Variant(_CENTRE, calibrated={"free": "graded", "occupied_prior": False}),
        "pfmatch+calsoft+prior": Variant(_CENTRE, calibrated={"free": "graded", "occupied_prior": True}),
        "pfmatch+calocc": Variant(_CENTRE, calibrated={"free": "pooled", "occupied_prior": False}),
        "pfmatch+calocc+prior": Variant(_CENTRE, calibrated={"free": "pooled", "occupied_prior": True}),
    }
    if variant in fixed:
        return fixed[variant]
    if variant == "live":
        return Variant(live_overrides())
    if variant == "live-screening":
        return Variant(merge(live_overrides(), {"screening": None}))
    if variant == "live-consensus-pf256":
        earlier = {
            "object_consensus": None,
            "particles": {"count": 256, "yaw_proposal": "prior", "process_std_xy": 0.3},
        }
        return Variant(merge(live_overrides(), earlier))
    if variant.startswith("live+") and variant in VARIANTS:
        return Variant(merge(live_overrides(), _live_options(variant.split("+")[1:])))
    if variant.startswith("delay") and variant[5:].split("+")[0].isdigit():
        comp = {"latency_compensation": True} if variant.endswith("+comp") else {}
        return Variant(comp, delay_ms=int(variant[5:].split("+")[0]))
    raise ValueError(f"unknown variant {variant!r}: {', '.join(VARIANTS)}")


def _live_options(tokens: list[str]) -> dict:
    """FusionConfig fields of the ``live+…`` variants' options (consensus, move, pfN, screening,
    trust (screening off: the two designs exclude each other), prioryaw, qSTD)."""
    over: dict = {}
    if "consensus" in tokens:
        over["object_consensus"] = ConsensusConfig(move_agents="move" in tokens)
    particles: dict = {}
    for t in tokens:
        if t.startswith("pf"):
            particles["count"] = int(t[2:])
        if t.startswith("q"):
            particles["process_std_xy"] = float(t[1:])
    if "screening" in tokens:
        over["screening"] = ScreeningConfig()
    if "trust" in tokens:
        over["trust_weighting"] = True
        over["screening"] = None
    if "prioryaw" in tokens:
        particles["yaw_proposal"] = "prior"
    return {**over, "particles": particles} if particles else over


def live_overrides() -> dict:
    """The settings of a bare ``cp-fusion`` (``FusionParams``' defaults, all but the seed) as a tree."""
    return FusionParams().model_dump(exclude={"seed"})


def base_overrides(p: EvalParams) -> dict:
    """FusionConfig fields every variant shares (the evaluation's sensor model)."""
    over: dict = {}
    if p.sensor_model is not None:
        over["sensor_model"] = SensorModel(p_m1_given_a1=p.sensor_model[0], p_m1_given_a0=p.sensor_model[1])
    return {**over, **(p.fusion_overrides or {})}


def calibration_key(variant: str) -> str | None:
    """Calibrated variants share a table when their other core settings are equal."""
    v = variant_setup(variant)
    if v.calibrated is None:
        return None
    return json.dumps(
        {k: (val.model_dump() if hasattr(val, "model_dump") else val) for k, val in sorted(v.overrides.items())},
        sort_keys=True,
    )


def fusion_config(world: World, p: EvalParams, variant: str, tables: dict[str, EvidenceTable]) -> FusionConfig:
    """The one ``FusionConfig`` a variant name stands for."""
    v = variant_setup(variant)
    over = merge(base_overrides(p), v.overrides)
    key = calibration_key(variant)
    if v.calibrated is not None and key is not None:
        over["evidence"] = CalibratedEvidence(table=tables[key], **v.calibrated)
    return paper_config(world.spec, **{"seed": p.seed, **over})
