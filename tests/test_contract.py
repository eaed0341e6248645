"""The wire contract: models, validation with named reasons, keys, JSON Schemas."""

from __future__ import annotations

import json
import math

import jsonschema
import numpy as np
import pytest
from helpers import samples

from cp_schemas import codec, grids, keys, models


@pytest.mark.parametrize("kind", sorted(samples.ALL))
def test_every_model_round_trips_through_the_codec(kind):
    msg = samples.ALL[kind]()
    back = codec.decode(type(msg), codec.encode(msg))
    assert back == msg


@pytest.mark.parametrize("kind", sorted(samples.ALL))
def test_generated_json_schema_validates_encoded_message(kind):
    msg = samples.ALL[kind]()
    schema = type(msg).model_json_schema()
    jsonschema.validate(json.loads(codec.encode(msg)), schema)


def _cpm_json(**ov) -> dict:
    d = json.loads(codec.encode(samples.cpm(n_objects=2)))
    for path, value in ov.items():
        node = d
        parts = path.split(".")
        for p in parts[:-1]:
            node = node[int(p)] if p.isdigit() else node[p]
        node[parts[-1]] = value
    return d


@pytest.mark.parametrize(
    "override,reason,field",
    [
        ({"originating_vehicle.x": float("nan")}, "not_finite", "originating_vehicle.x"),
        ({"objects.1.vx": 500.0}, "out_of_range", "objects.1.vx"),
        ({"objects.0.existence_confidence": 1.5}, "out_of_range", "objects.0.existence_confidence"),
        ({"header.protocol_version": 1}, "wrong_version", "header.protocol_version"),
        ({"header.station_id": -1}, "out_of_range", "header.station_id"),
        ({"header.evil": 1}, "unknown_field", "header.evil"),
        ({"sensors.0.fov_deg": 400}, "out_of_range", "sensors.0.fov_deg"),
        ({"objects.0.measurement_age_ms": 5000}, "out_of_range", "objects.0.measurement_age_ms"),
    ],
)
def test_bad_fields_are_rejected_with_reason_and_field(override, reason, field):
    payload = json.dumps(_cpm_json(**override), allow_nan=True).encode()
    with pytest.raises(codec.Rejected) as exc:
        codec.decode(models.CPM, payload)
    assert exc.value.reason == reason
    assert exc.value.field == field
    assert field in str(exc.value)


def test_list_lengths_are_bounded():
    d = _cpm_json()
    d["objects"] = d["objects"] * 200  # 400 > 255
    with pytest.raises(codec.Rejected) as exc:
        codec.decode(models.CPM, json.dumps(d).encode())
    assert exc.value.reason == "too_long" and exc.value.field == "objects"


def test_oversized_and_broken_payloads_are_rejected_before_parsing():
    with pytest.raises(codec.Rejected, match="too_large"):
        codec.decode(models.CPM, b"[" * (300 * 1024))
    with pytest.raises(codec.Rejected, match="truncated_json"):
        codec.decode(models.CPM, b'{"header": {"protocol_version": 1')
    with pytest.raises(codec.Rejected, match="malformed_json"):
        codec.decode(models.CPM, b"\x00\xff\xfe")
    with pytest.raises(codec.Rejected, match="empty"):
        codec.decode(models.CPM, b"")


def test_reject_counter_counts_by_reason_and_field():
    c = codec.RejectCounter()
    for payload in (b"{", b"{", json.dumps(_cpm_json(**{"objects.0.x": 1e9})).encode()):
        try:
            codec.decode(models.CPM, payload)
        except codec.Rejected as rej:
            c.add(rej, "k")
    assert c.snapshot() == {"truncated_json": 2, "out_of_range:objects.0.x": 1}
    assert c.total == 3


def test_keys_build_and_parse():
    k = keys.cpm("roundabout", 42)
    assert k == "cp/roundabout/cpm/42"
    p = keys.parse(k)
    assert (p.scenario, p.kind, p.station_id, p.model) == ("roundabout", "cpm", 42, models.CPM)
    assert keys.parse(keys.alive("s", "agent", 3)).role == "agent"
    assert keys.parse(keys.real("s", 4)).station_id == 4 and keys.model_for_key(keys.real("s", 4)) is models.CPM
    assert keys.model_for_key(keys.grid("s", "north")) is models.FusedGrid
    assert keys.model_for_key(keys.truth("s")) is models.GroundTruth
    for bad in ("cp/s/cpm/abc", "zz/s/cpm/1", "cp/s/unknown", "cp/s/truth/extra"):
        with pytest.raises(keys.KeyError_):
            keys.parse(bad)
    with pytest.raises(keys.KeyError_):
        keys.cpm("bad scenario/with slash", 1)


def test_grid_array_round_trip_and_layout():
    a = np.random.default_rng(0).random((7, 11)).astype(np.float32)
    g = grids.grid_from_array(a, field="occupancy", origin_x=-3.0, origin_y=4.0, resolution=0.2, stamp_ns=12)
    assert g.column_count == 11 and g.row_count == 7 and g.row_stride == 44 and g.cell_stride == 4
    assert g.fields[0].type == models.NumericType.FLOAT32
    np.testing.assert_array_equal(grids.array_from_grid(g, "occupancy"), a)
    with pytest.raises(ValueError):
        models.FoxgloveGrid.model_validate({**g.model_dump(), "row_stride": 43})


def test_time_conversion():
    t = models.Time.from_ns(1_500_000_000_123)
    assert (t.sec, t.nsec) == (1500, 123) and t.to_ns() == 1_500_000_000_123
    assert math.isclose(models.ANGLE, 2 * math.pi, abs_tol=1e-8)
