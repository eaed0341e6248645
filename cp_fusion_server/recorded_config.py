"""The server's settings as a reliability report recorded them, in either layout, as today's tree.

Every reliability report records the server's settings (``config_json``); ``cp-log reproduce``
and ``cp-eval --mcap`` rebuild the fusion from them through ``from_recorded`` alone.

Two layouts exist:

* the configuration tree (``ServerConfig.recorded_json``): the sections ``region``,
  ``admission``, ``fusion``, ``output`` and ``run``, each a JSON object, always all recorded;
* the flat layout, recorded before the tree (cp-fusion up to commit ce8d42b): one level of
  fields (``particles``, ``pf_process_std``, ``motion_model``, ``grid_size``, ...), where
  ``region`` was the region's name, a string.

A report is in the flat layout when none of the tree's sections is an object in it (a flat
report has no such key but ``region``, and that one is a string). Its fields are translated
field by field (``flat_to_tree``); a field the old server did not have is an error naming it,
since the run it describes cannot be rebuilt.

A setting added later with a default that changes the output is pinned for a report that does
not have it to what the run it describes ran with (``PINNED``): screening's ``persist_m``
(phantom / denial persistence) is 0, off, in a screening section recorded without it.
"""

from __future__ import annotations

import json
import math
from typing import Any

from cp_schemas import config_tree
from cp_schemas.errors import ConfigurationError

from .config import SECTIONS, ServerConfig

__all__ = ["FLAT_DEFAULTS", "PINNED", "flat_to_tree", "from_recorded", "is_flat"]

# Every field of the flat ServerConfig (commit ce8d42b) and its default there: a bare old
# cp-fusion ran with these, so a field a flat report leaves out takes this value (not the
# tree's default, should the two ever differ).
FLAT_DEFAULTS: dict[str, Any] = {
    "scenario": "roundabout",
    "region": "main",
    "center_x": 0.0,
    "center_y": 0.0,
    "grid_size": 400,
    "resolution": 0.5,
    "tile": None,
    "overlap_m": 0.0,
    "zone_m": 0.0,
    "period_ms": 100.0,
    "max_age_ms": 500.0,
    "max_future_ms": 500.0,
    "admit": "alive",
    "max_stations": 256,
    "evict_after_s": 10.0,
    "clock": "auto",
    "fusion_stamp": "sim-step",
    "static_map": "none",
    "static_map_sha256": None,
    "tracking": "reset",
    "latency_compensation": True,
    "trust_weighting": False,
    "screening": None,
    "dilation_m": 0.0,
    "uncertainty_band": 0.1,
    "cov_threshold_m": 0.5,
    "p_hit": 0.904,
    "p_false_alarm": 0.0056,
    "motion_model": "centre",
    "particles": 1024,
    "pf_process_std": 0.15,
    "pf_yaw_proposal": "optimal",
    "evidence": {"kind": "soft", "sigma_scale": 0.5},
    "registration": False,
    "cooperative_localization": False,
    "object_consensus": "agents",
    "seed": 0,
    "grid_encoding": "u8+zstd",
    "workers": 0,
    "duration_s": 0.0,
    "follow": None,
}

# What the old core ran with for the settings the flat layout did not expose (its FusionConfig
# and PFParams defaults at ce8d42b), pinned so that a later default of the tree cannot change
# an old run's reproduction. An optional stage switched on took its config's defaults ({}),
# which tests/test_recorded_config.py compares with the old code's.
_OLD_CORE: dict[str, Any] = {
    "tracking_tau_s": 1.0,
    "tracking_clamp": 8.0,
    "sensor_models": {},
    "trust_scale_m2": 2.0,
    "ego_footprint_occupied": True,
    "objects_follow_pose_correction": True,
    "min_existence_conf": 0.0,
    "bin_scale": 1.0,
}
_OLD_FILTER: dict[str, Any] = {
    "process_std_yaw": 0.05,
    "max_gap_s": 2.0,
    "wheelbase": 2.7,
    "max_steer": math.radians(40.0),
    "lost_sigma": 8.0,
    "min_std_xy": 0.02,
    "min_std_yaw": 0.002,
}
_CONSENSUS = {"off": None, "boxes": {"move_agents": False}, "agents": {"move_agents": True}}


# settings added after recordings were made, and what a recording without them ran with
PINNED: dict[str, dict[str, Any]] = {"screening": {"persist_m": 0.0}}


def _pinned(fusion: dict[str, Any]) -> dict[str, Any]:
    """``fusion`` with each later setting its recorded stage leaves out set to what that run had."""
    out = dict(fusion)
    for stage, fields in PINNED.items():
        v = out.get(stage)
        if v is True:
            v = {}
        if isinstance(v, dict):
            out[stage] = {**fields, **v}
    return out


def is_flat(doc: dict[str, Any]) -> bool:
    """The flat layout: no section of the tree is an object (see the module's note)."""
    return not any(isinstance(doc.get(name), dict) for name in SECTIONS)


def flat_to_tree(flat: dict[str, Any]) -> dict[str, Any]:
    """A flat report's settings as the whole tree (every setting that decides the output given)."""
    unknown = sorted(set(flat) - set(FLAT_DEFAULTS))
    if unknown:
        raise ConfigurationError(
            f"recorded settings (flat layout, before the configuration tree): unknown field {unknown[0]!r}"
            + (f" (and {', '.join(map(repr, unknown[1:]))})" if unknown[1:] else "")
        )
    s = {**FLAT_DEFAULTS, **flat}
    if s["object_consensus"] not in _CONSENSUS:
        raise ConfigurationError(
            f"recorded settings (flat layout): object_consensus {s['object_consensus']!r} is not off, boxes or agents"
        )
    return {
        "scenario": s["scenario"],
        "region": {
            "name": s["region"],
            "center": [s["center_x"], s["center_y"]],
            **_pick(s, "grid_size", "resolution", "tile", "overlap_m", "zone_m", "static_map", "static_map_sha256"),
        },
        "admission": _pick(s, "max_age_ms", "max_future_ms", "admit", "max_stations", "evict_after_s"),
        "fusion": {
            **_OLD_CORE,
            "tracking_mode": s["tracking"],
            "sensor_model": {"p_m1_given_a1": s["p_hit"], "p_m1_given_a0": s["p_false_alarm"]},
            "dilation_margin": s["dilation_m"],
            "uncertainty_band": s["uncertainty_band"],
            "cov_threshold": s["cov_threshold_m"],
            **_pick(s, "latency_compensation", "trust_weighting", "screening", "evidence", "seed"),
            "particles": {
                **_OLD_FILTER,
                "count": s["particles"],
                "motion_model": s["motion_model"],
                "process_std_xy": s["pf_process_std"],
                "yaw_proposal": s["pf_yaw_proposal"],
            },
            "registration": {} if s["registration"] else None,
            "cooperative_localization": {} if s["cooperative_localization"] else None,
            "object_consensus": _CONSENSUS[s["object_consensus"]],
        },
        "output": {"stamp": s["fusion_stamp"], **_pick(s, "period_ms", "clock", "grid_encoding")},
        "run": _pick(s, "workers", "duration_s", "follow"),
    }


def _pick(s: dict[str, Any], *names: str) -> dict[str, Any]:
    return {n: s[n] for n in names}


def from_recorded(config_json: str) -> ServerConfig:
    """The ``ServerConfig`` a report's ``config_json`` describes, in either layout; a setting that
    cannot be rebuilt is a ConfigurationError naming it."""
    try:
        doc = json.loads(config_json)
    except ValueError as err:
        raise ConfigurationError(f"recorded settings: not JSON ({err})") from None
    if not isinstance(doc, dict):
        raise ConfigurationError("recorded settings: not an object of settings")
    if not is_flat(doc):
        if isinstance(doc.get("fusion"), dict):
            doc = {**doc, "fusion": _pinned(doc["fusion"])}
        return config_tree.build(ServerConfig, doc)
    try:
        tree = flat_to_tree(doc)
        return config_tree.build(ServerConfig, {**tree, "fusion": _pinned(tree["fusion"])})
    except ConfigurationError as err:
        raise ConfigurationError(f"recorded settings (flat layout, translated): {err}") from None
