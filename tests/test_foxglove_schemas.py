"""Every schema in a log is one Foxglove's and Lichtblick's JSON-schema parser reads."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from helpers import samples

from cp_schemas import codec, models
from cp_schemas.jsonschema_flat import foxglove_schema, problems
from sim_bridge.mcap_io import grid_store, reader, registry, visuals

T0 = 1_700_000_000_000_000_000


def log_schema_problems(path: Path) -> dict[str, list[str]]:
    """{schema name: problems} for every schema of a recording (protobuf ones: foxglove-sdk's)."""
    out: dict[str, list[str]] = {}
    for lm in reader.iter_messages(path):
        name = lm.schema.name
        if name in out:
            continue
        if lm.schema.encoding == grid_store.PROTOBUF:
            out[name] = [] if bytes(lm.schema.data) == grid_store.schema_bytes() else ["not foxglove-sdk's schema"]
        else:
            assert lm.schema.encoding == "jsonschema", name
            out[name] = problems(json.loads(lm.schema.data))
    return out


def test_every_wire_model_has_a_foxglove_readable_schema():
    for model in (*models.WIRE_MODELS, registry.RejectedMessage):
        s = foxglove_schema(model)
        assert problems(s) == [] and "$defs" not in s, model.__name__
    for name in (visuals.SCENE_UPDATE, visuals.FRAME_TRANSFORM):
        assert problems(visuals.schema(name)) == []


def test_the_check_rejects_what_the_parser_rejects():
    raw = models.GroundTruth.model_json_schema()  # pydantic as is: $ref, anyOf null, tuples
    assert problems(raw)
    obj = {
        "type": "object",
        "properties": {
            "a": {"anyOf": [{"type": "integer"}, {"type": "null"}]},
            "b": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
            "c": {"type": "object", "additionalProperties": {"type": "integer"}},
            "d": {"oneOf": [{"const": "x"}]},
            "e": {"type": "integer", "enum": [1, 2]},
        },
    }
    assert [p.split(":")[0] for p in problems(obj)] == ["/a", "/b[]", "/c", "/d"]


@pytest.mark.parametrize(
    "msg",
    [
        samples.cpm(),
        samples.view(),
        samples.fused_grid(),
        samples.uncertainty_map(),
        samples.reliability_report(),
        samples.ground_truth(),
    ],
)
def test_messages_validate_against_their_flattened_schema(msg):
    jsonschema.validate(json.loads(codec.encode(msg)), foxglove_schema(type(msg)))


def test_occluder_pairs_and_unset_station_ids():
    """Points are {x, y} objects now; [x, y] pairs from older senders and logs still read.
    An unconnected vehicle leaves station_id out rather than sending null."""
    old = {
        "protocol_version": models.PROTOCOL_VERSION,
        "time_ns": 1,
        "step": 0,
        "vehicles": [{"vehicle_id": "v", "station_id": None, "x": 0, "y": 0, "yaw": 0, "length": 4, "width": 2}],
        "occluders": [{"occluder_id": "b", "points": [[0, 0], [1, 0], [1, 1]]}],
    }
    gt = codec.decode(models.GroundTruth, json.dumps(old).encode())
    assert gt.occluders[0].xy() == [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]
    out = json.loads(codec.encode(gt))
    assert out["occluders"][0]["points"][1] == {"x": 1.0, "y": 0.0}
    assert "station_id" not in out["vehicles"][0]
    assert codec.decode(models.GroundTruth, codec.encode(gt)) == gt
