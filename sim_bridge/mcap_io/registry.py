"""Schema registry: which MCAP schema and channel each key and message type gets.

- Raw channels: one per bus key, topic = the key, message encoding ``json``, the payload
  exactly as received. Their schema is the JSON Schema generated from the pydantic model,
  flattened into what Foxglove/Lichtblick parse (``cp_schemas.jsonschema_flat.foxglove_schema``:
  no ``$ref``, no nullable unions, no tuples), encoding ``jsonschema``, named ``cp_schemas.<Model>``;
  one schema per message type, shared by all keys of that type.
- Visual channels: Foxglove well-known types (``foxglove.SceneUpdate``,
  ``foxglove.FrameTransform``) with JSON Schemas derived from foxglove-sdk's, topics under
  ``viz/``; grids as protobuf ``foxglove.Grid`` holding the grid's only copy of its cells
  (``grid_store``: the raw grid channel keeps the rest of the message).
- The rejected channel ``cp/_rejected``: messages that failed decoding, with the reason.

Channel metadata ``cp.kind`` (``raw`` | ``visual`` | ``rejected``) tells replay and
``cp-log`` which channel is which; raw channels also carry ``cp.model``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from typing import Any

from pydantic import BaseModel, Field

from cp_schemas import keys, models
from cp_schemas.jsonschema_flat import foxglove_schema

from . import visuals

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
SCHEMA_PREFIX = "cp_schemas."

KIND_RAW = "raw"
KIND_VISUAL = "visual"
KIND_REJECTED = "rejected"

REJECTED_TOPIC = "cp/_rejected"
VIZ_PREFIX = "viz/"


class RejectedMessage(BaseModel):
    """A bus message that failed to decode, kept in the log for post-mortem."""

    key: str = Field(description="the key it arrived on")
    reason: str = Field(description="codec rejection reason, e.g. malformed_json")
    field: str = ""
    detail: str = ""
    receive_time_ns: int = Field(ge=0)
    payload_size: int = Field(ge=0)
    payload_b64: str = Field(description="the payload (maybe truncated), base64")
    truncated: bool = False


MODELS_BY_NAME: dict[str, type[models.Strict]] = {
    m.__name__: m for m in (*models.WIRE_MODELS, *keys.KIND_MODEL.values())
}


@cache
def model_schema_bytes(model: type[BaseModel]) -> bytes:
    """The model's JSON Schema as Foxglove/Lichtblick read it (``cp_schemas.jsonschema_flat``)."""
    return json.dumps(foxglove_schema(model), separators=(",", ":"), sort_keys=True).encode()


def schema_name(model: type[BaseModel]) -> str:
    if model is RejectedMessage:
        return "cp_hybrid.RejectedMessage"
    return SCHEMA_PREFIX + model.__name__


def model_for_schema_name(name: str) -> type[models.Strict] | None:
    if name.startswith(SCHEMA_PREFIX):
        return MODELS_BY_NAME.get(name[len(SCHEMA_PREFIX) :])
    return None


def model_for_key(key: str) -> type[models.Strict] | None:
    try:
        return keys.model_for_key(key)
    except keys.KeyError_:
        return None


def stamp_ns(msg: Any) -> int:
    """A message's generation stamp (ns) -- the MCAP ``publish_time``."""
    header = getattr(msg, "header", None)
    if header is not None and hasattr(header, "generation_time_ns"):
        return int(header.generation_time_ns)
    t = getattr(msg, "time_ns", None)
    return int(t) if t is not None else 0


GRID_MODELS = (models.FusedGrid, models.UncertaintyMap, models.TruthGrid)


def viz_topics(key: str) -> dict[str, str]:
    """Visual topics derived from a raw key (``cp/<s>/grid/<r>`` -> ``viz/<s>/grid/<r>``)."""
    p = keys.parse(key)
    base = f"{VIZ_PREFIX}{p.scenario}"
    if p.kind in ("grid", "uncertainty"):
        return {"grid": f"{base}/{p.kind}/{p.ident}"}
    if p.kind == "cpm":
        return {"scene": f"{base}/agents", "tf": f"{base}/tf"}
    if p.kind == "truth":
        return {"scene": f"{base}/truth"}
    if p.kind == "truthgrid":
        return {"grid": f"{base}/truthgrid"}
    return {}


@dataclass(frozen=True)
class Described:
    """Everything the recorder needs to write one decoded message, asked of the registry once."""

    model: type[BaseModel]
    stamp_ns: int
    visuals: list[tuple[str, str, dict]]


def describe(key: str, msg: BaseModel, *, with_visuals: bool = True) -> Described:
    """Model, MCAP publish stamp and visual channels of one decoded message."""
    return Described(type(msg), stamp_ns(msg), visuals_for(key, msg) if with_visuals else [])


def visuals_for(key: str, msg: Any) -> list[tuple[str, str, dict]]:
    """[(topic, foxglove schema name, json dict)] to write beside the raw message. Grids are
    not here: their visual channel holds their cells (``grid_store``), written by the writer."""
    out: list[tuple[str, str, dict]] = []
    try:
        topics = viz_topics(key)
    except keys.KeyError_:
        return out
    if isinstance(msg, models.CPM):
        out.append((topics["scene"], visuals.SCENE_UPDATE, visuals.cpm_to_scene_update(msg)))
        out.append((topics["tf"], visuals.FRAME_TRANSFORM, visuals.cpm_frame_transform(msg)))
    elif isinstance(msg, models.GroundTruth):
        out.append((topics["scene"], visuals.SCENE_UPDATE, visuals.truth_to_scene_update(msg)))
    return out
