"""The object container as columns (cp_schemas.etsi.columns) against the generic path: the same
bytes as asn1tools when encoding, and when decoding either the same objects and drop counts as the
value-dict path or a decline (then the generic path decides) — never an acceptance of bits the
generic decoder rejects, on mutated and truncated containers and whole datagrams."""

from __future__ import annotations

import random

import pytest
from helpers.etsi_asn1 import asn1_dir

from cp_bench.etsi import simulated_cpms, synthetic_cpm
from cp_schemas import models
from cp_schemas.etsi import asn1
from cp_schemas.etsi import convert as cv
from cp_schemas.etsi.codec import EtsiCodec, EtsiRejected, column_layout
from cp_schemas.etsi.columns import objects_from_columns
from cp_schemas.geodesy import Origin

CTX = cv.GeoContext(Origin(48.2656, 11.6707, 480.0), utc_offset_ns=1_797_163_200 * 10**9)


@pytest.fixture(scope="module")
def spec():
    return asn1.load(asn1_dir())


def _odd_cpm() -> models.CPM:
    """Every class, special values (out of range, unavailable, zero size), extreme ids and ages."""
    objs = [
        models.PerceivedObject(
            object_id=(65535 if i % 7 == 0 else i),
            x=(1500.0 if i == 3 else -20.0 + i),
            y=(-1400.0 if i == 4 else 5.0 * (i % 5)),
            vx=(119.0 if i == 5 else 0.3 * i),
            vy=-1.1,
            yaw=-3.14 + 0.3 * i,
            length=(0.0 if i == 6 else 30.0 if i == 7 else 4.5),
            width=0.04 * i,
            x_std=(0.0 if i == 8 else 50.0 if i == 9 else 0.1 * i),
            y_std=0.2,
            existence_confidence=(i % 11) / 10.0,
            classification=c,
            measurement_age_ms=(-2048 if i == 1 else 2047 if i == 2 else -i),
        )
        for i, c in enumerate(models.ObjectClass)
    ]
    base = synthetic_cpm(0)
    return base.model_copy(update={"objects": objs})


def test_encode_is_byte_identical_to_asn1tools(spec) -> None:
    cols, dicts = EtsiCodec(spec, CTX), EtsiCodec(spec, CTX, fast=False)
    assert column_layout(spec) is not None
    cpms = [_odd_cpm(), *simulated_cpms(3.0, seed=7), *(synthetic_cpm(n, seed=n) for n in (1, 2, 30, 61, 255))]
    for cpm in cpms:
        assert cols.encode(cpm) == dicts.encode(cpm)
        assert cols.encode_segments(cpm) == dicts.encode_segments(cpm)
    assert cols.stats.columns_encoded >= len(cpms)


def test_decode_gives_the_value_dict_paths_objects(spec) -> None:
    cols, dicts = EtsiCodec(spec, CTX), EtsiCodec(spec, CTX, fast=False)
    for cpm in [_odd_cpm(), synthetic_cpm(0), synthetic_cpm(30, seed=3)]:
        data = cols.encode(cpm)
        a, b = cols.decode(data), dicts.decode(data)
        assert a.columns is not None and b.columns is None
        got, want = cols.to_cpm(a, seq=4), dicts.to_cpm(b, seq=4)
        assert got == want
        assert a.containers[5] == b.containers[5]  # the value dict is still there, decoded on demand
    assert cols.stats.columns_decoded == 3 and cols.stats.dicts_decoded == 0


def _flipped(data: bytes, rng: random.Random, n: int, first_bit: int) -> bytes:
    b = bytearray(data)
    for _ in range(n):
        i = rng.randrange(first_bit, len(b) * 8)
        b[i // 8] ^= 0x80 >> (i % 8)
    return bytes(b)


def _generic(spec, data: bytes):
    try:
        return spec.compiled.decode("PerceivedObjectContainer", data, check_constraints=True)
    except Exception:
        return None


def test_mutated_containers_decode_equal_or_decline(spec) -> None:
    """Flip bits / truncate a container: a column decode only ever yields what the generic decode gives."""
    layout = column_layout(spec)
    vehicle_set = spec.values_allowed("ObjectClass.vehicleSubClass")
    etsi = EtsiCodec(spec, CTX)
    cpm = _odd_cpm()
    ref = cv.reference_of(CTX, cpm.originating_vehicle.x, cpm.originating_vehicle.y)
    good = layout.encode(*cv.object_columns(cpm.objects, CTX, ref), len(cpm.objects))
    assert good == etsi._fast.encode("PerceivedObjectContainer", cv.object_container(
        cv.perceived_objects(cpm.objects, CTX, ref), len(cpm.objects)))  # fmt: skip
    rng = random.Random(5)
    taken = declined = rejected_by_both = 0
    for trial in range(1500):
        b = _flipped(good, rng, 1 + trial % 3, 0)
        data = b[: rng.randrange(1, len(b) + 1)] if trial % 10 == 0 else b
        got, want = layout.decode(data), _generic(spec, data)
        if got is None:
            declined += 1
            rejected_by_both += want is None
            continue
        assert want is not None, f"columns accepted bits the generic decoder rejects: {data.hex()}"
        taken += 1
        assert objects_from_columns(*got, CTX, ref) == cv.objects_back(want["perceivedObjects"], CTX, ref, vehicle_set)
        assert int(got[0]["n"][0]) == want["numberOfPerceivedObjects"]
    assert taken > 100 and declined > 100 and rejected_by_both > 50  # both branches really ran


def test_hostile_datagrams_get_the_dict_paths_verdict(spec) -> None:
    cols, dicts = EtsiCodec(spec, CTX), EtsiCodec(spec, CTX, fast=False)
    good = cols.encode(_odd_cpm())
    rng = random.Random(11)

    def verdict(codec: EtsiCodec, data: bytes):
        try:
            return codec.to_cpm(codec.decode(data), seq=0)
        except EtsiRejected as e:
            return e.reason

    for trial in range(400):
        data = _flipped(good, rng, 1 + trial % 4, 48)  # keep the ITS PDU header so the containers are reached
        assert verdict(cols, data) == verdict(dicts, data), data.hex()
    assert cols.stats.columns_decoded > 50 and cols.stats.dicts_decoded > 20


def test_other_shapes_go_through_the_value_dicts(spec) -> None:
    etsi = EtsiCodec(spec, CTX)
    d = etsi.decode(etsi.encode(synthetic_cpm(3)))
    objects = d.containers[5]["perceivedObjects"]
    objects[0]["velocity"] = ("polarVelocity", {"velocityMagnitude": {"speedValue": 500, "speedConfidence": 3},
                                                "velocityDirection": {"value": 900, "confidence": 5}})  # fmt: skip
    objects[1]["classification"] = objects[1]["classification"] * 2  # two entries
    data = etsi.pack(d.station_id, d.management, sorted(d.containers.items()))
    back = etsi.decode(data)
    assert back.columns is None and etsi.stats.dicts_decoded == 1
    cpm, dropped = etsi.to_cpm(back, seq=0)
    assert len(cpm.objects) == 3 and dropped == {}
    assert cpm.objects[0].vx == pytest.approx(0.0, abs=1e-4) and cpm.objects[0].vy == pytest.approx(5.0, abs=1e-4)


def test_rotation_matrices_equal_the_ecef_rotation() -> None:
    """The 2x2 matrices the conversions use are ``Origin.vectors_from_map`` / ``vectors_to_map``."""
    import numpy as np

    rng = np.random.default_rng(3)
    x, y = rng.uniform(-2000, 2000, 200), rng.uniform(-2000, 2000, 200)
    for lat, lon, px, py in [(48.2656, 11.6707, 3.0, -4.0), (-33.9, 151.2, 900.0, -1200.0), (64.1, -21.9, -50.0, 7.0)]:
        ctx = cv.GeoContext(Origin(lat, lon, 30.0))
        ref = cv.reference_of(ctx, px, py)
        (f00, f01), (f10, f11) = cv._from_map_matrix(ctx, ref)
        east, north = ctx.origin.vectors_from_map(ref.lat, ref.lon, x, y)
        assert np.abs(f00 * x + f01 * y - east).max() < 1e-12 and np.abs(f10 * x + f11 * y - north).max() < 1e-12
        (m00, m01), (m10, m11) = cv._to_map_matrix(ctx, ref)
        mx, my = ctx.origin.vectors_to_map(ref.lat, ref.lon, x, y)
        assert np.abs(m00 * x + m01 * y - mx).max() < 1e-12 and np.abs(m10 * x + m11 * y - my).max() < 1e-12
