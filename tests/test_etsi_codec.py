"""ETSI CPM V2.1.1 in UPER: asn1tools pitfalls and their workarounds, lossless round trips within
ETSI's resolution, special values as the CDD defines them, and hostile bytes rejected by reason."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import asn1tools
import pytest
from helpers.etsi_asn1 import asn1_dir

from cp_bench.etsi import synthetic_cpm
from cp_schemas import codec, models
from cp_schemas.etsi import asn1, classes
from cp_schemas.etsi import units as u
from cp_schemas.etsi.codec import EtsiCodec, EtsiRejected
from cp_schemas.etsi.convert import GeoContext
from cp_schemas.geodesy import Origin

UTC_2026 = 1_797_163_200 * 10**9


@pytest.fixture(scope="module")
def spec():
    return asn1.load(asn1_dir())


@pytest.fixture(scope="module")
def etsi(spec):
    return EtsiCodec(spec, GeoContext(Origin(48.2656, 11.6707, 480.0), utc_offset_ns=UTC_2026))


def test_value_set_bug_of_asn1tools_and_the_per_range_workaround(spec) -> None:
    raw = asn1tools.compile_files(sorted(str(p) for p in asn1_dir().glob("*.asn")), "uper", encoding="latin-1")
    bad = raw.encode("ObjectClass", ("vehicleSubClass", int(models.ObjectClass.BUS)))
    with pytest.raises(asn1tools.DecodeError):  # asn1tools cannot read its own encoding of the value set
        raw.decode("ObjectClass", bad)
    # X.691: the union (unknown|passengerCar..tram|agricultural) is PER-visible as (0..14): ext bit 0,
    # CHOICE index 00 (4 root alternatives), then 4 bits -> bus (6) = 0 00 0110 + padding = 0x0C
    good = spec.compiled.encode("ObjectClass", ("vehicleSubClass", 6))
    assert good == bytes([0x0C])
    assert spec.compiled.decode("ObjectClass", good) == ("vehicleSubClass", 6)
    assert spec.values_allowed("ObjectClass.vehicleSubClass") == {0, 5, 6, 7, 8, 9, 10, 11, 14}
    # PER cannot enforce the set; our reader does: a pedestrian as vehicleSubClass is refused
    with pytest.raises(ValueError, match="value set"):
        classes.from_etsi(("vehicleSubClass", 1), spec.values_allowed("ObjectClass.vehicleSubClass"))


def test_jer_does_not_compile_so_the_readable_form_is_the_json_cpm(etsi) -> None:
    with pytest.raises(asn1tools.CompileError, match="OpenType"):
        asn1tools.compile_files(sorted(str(p) for p in asn1_dir().glob("*.asn")), "jer", encoding="latin-1")
    cpm = synthetic_cpm(5)
    back, _ = etsi.to_cpm(etsi.decode(etsi.encode(cpm)), seq=0)
    readable = codec.encode(back)  # the JSON contract, validated on the way back in
    assert etsi.encode(codec.decode(models.CPM, readable)) == etsi.encode(cpm)


def test_class_numbers_are_etsi_numbers_and_the_table_is_one_to_one(spec) -> None:
    named = asn1.parse(asn1_dir())["ETSI-ITS-CDD"]["types"]["TrafficParticipantType"]["named-numbers"]
    for name, number in named.items():
        if number <= 14:
            ours = models.ObjectClass(number).name.replace("_", "").lower()
            assert ours == name.lower(), (name, number)
    forms = set()
    for c in models.ObjectClass:
        form = classes.to_etsi(c)
        enc = spec.compiled.encode("ObjectClass", form)
        assert classes.from_etsi(spec.compiled.decode("ObjectClass", enc)) is c
        forms.add(repr(form))
    assert len(forms) == len(list(models.ObjectClass))  # no two classes share an ETSI form


def _close_angle(a: float, b: float, tol: float) -> bool:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi) <= tol


def test_project_to_etsi_and_back_within_etsi_resolution(etsi) -> None:
    cpm = synthetic_cpm(30, seed=3)
    back, dropped = etsi.to_cpm(etsi.decode(etsi.encode(cpm)), seq=cpm.header.seq, source=models.SourceKind.VIRTUAL)
    assert dropped == {} and len(back.objects) == 30
    assert back.header.generation_time_ns == cpm.header.generation_time_ns  # ms stamps are exact
    ov, ob = cpm.originating_vehicle, back.originating_vehicle
    assert math.hypot(ov.x - ob.x, ov.y - ob.y) < 0.009  # 1e-7 deg reference position
    assert _close_angle(ov.yaw, ob.yaw, math.radians(0.05))
    assert 0 <= ob.x_std - ov.x_std <= 0.01 / u.Z95 and 0 <= ob.y_std - ov.y_std <= 0.01 / u.Z95
    for a, b in zip(cpm.objects, back.objects, strict=True):
        assert a.object_id == b.object_id and a.classification == b.classification
        assert abs(a.x - b.x) <= 0.0051 and abs(a.y - b.y) <= 0.0051  # 0.01 m offsets
        assert abs(a.vx - b.vx) <= 0.0051 and abs(a.vy - b.vy) <= 0.0051
        assert _close_angle(a.yaw, b.yaw, math.radians(0.05))
        assert abs(a.length - b.length) <= 0.05 and abs(a.width - b.width) <= 0.05
        assert 0 <= b.x_std - a.x_std <= 0.01 / u.Z95
        assert abs(a.existence_confidence - b.existence_confidence) <= 1 / 30 + 1e-9
    s0, s1 = cpm.sensors[0], back.sensors[0]
    assert (s0.fov_deg, s0.range_m, s0.sensor_type) == (s1.fov_deg, s1.range_m, s1.sensor_type)


def test_etsi_to_project_and_back_is_bit_exact(etsi) -> None:
    for n in (0, 1, 30, 60):
        first = etsi.encode(synthetic_cpm(n, seed=n))
        cpm, _ = etsi.to_cpm(etsi.decode(first), seq=0)
        assert etsi.encode(cpm) == first, n


def test_special_values_follow_the_cdd(etsi, spec) -> None:
    far = models.PerceivedObject(object_id=1, x=1500.0, y=0.0)
    big = models.PerceivedObject(object_id=2, x=10.0, y=0.0, x_std=50.0, y_std=0.0, length=30.0, width=0.0)
    cpm = synthetic_cpm(0).model_copy(update={"objects": [far, big]})
    d = etsi.decode(etsi.encode(cpm))
    raw = d.containers[5]["perceivedObjects"]
    assert raw[0]["position"]["xCoordinate"]["value"] == 131071  # positiveOutOfRange
    assert raw[1]["position"]["xCoordinate"]["confidence"] == 4095  # outOfRange (> 40.94 m at 95 %)
    assert raw[1]["position"]["yCoordinate"]["confidence"] == 4096  # unavailable (std not given)
    assert raw[1]["objectDimensionX"]["value"] == 255 and raw[1]["objectDimensionY"]["value"] == 1
    back, dropped = etsi.to_cpm(d, seq=0)
    assert dropped == {"position_out_of_range": 1}  # an object somewhere beyond 1310 m is not placed
    (o,) = back.objects
    assert o.x_std == pytest.approx(40.95 / u.Z95) and o.y_std == 0.0 and o.length == 25.5
    with pytest.raises(u.Unrepresentable, match="range_m"):  # StandardLength12b has no outOfRange
        etsi.encode(cpm.model_copy(update={"sensors": [models.SensorInfo(range_m=500.0)]}))
    early = cpm.model_copy(update={"header": cpm.header.model_copy(update={"generation_time_ns": 0})})
    with pytest.raises(u.Unrepresentable, match="2004"):
        EtsiCodec(spec, GeoContext(Origin(0.0, 0.0), utc_offset_ns=0)).encode(early)


def test_timestamp_its_counts_leap_seconds() -> None:
    assert u.its_timestamp(1_072_915_200 * 10**9) == 0  # 2004-01-01T00:00:00Z
    # 2026: 5 leap seconds since 2004 (2005, 2008, 2012, 2015, 2016)
    assert u.its_timestamp(UTC_2026) == UTC_2026 // 10**6 - 1_072_915_200_000 + 5000
    for t in (UTC_2026, UTC_2026 + 123_000_000, 1_136_073_600 * 10**9 + 5_000_000_000):
        assert u.utc_ns(u.its_timestamp(t)) == t


@pytest.mark.parametrize(
    "payload,reason",
    [
        (b"", "malformed_uper"),
        (b"\x00", "malformed_uper"),
        (b"\xff" * 40, "not_cpm_v2"),
        (b"\x02\x0e" + b"\xff" * 40, "malformed_uper"),
        (b"\x02\x02" + b"\x00" * 20, "not_cpm_v2"),
    ],
)
def test_hostile_datagrams_are_rejected_by_reason(etsi, payload: bytes, reason: str) -> None:
    with pytest.raises(EtsiRejected) as e:
        etsi.decode(payload)
    assert e.value.reason == reason


def test_truncated_cpm_is_rejected(etsi) -> None:
    good = etsi.encode(synthetic_cpm(10))
    for cut in (5, len(good) // 2, len(good) - 1):
        with pytest.raises(EtsiRejected):
            etsi.decode(good[:cut])


def test_missing_asn1_dir_says_what_to_do(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv(asn1.ENV, raising=False)
    with pytest.raises(asn1.Asn1Missing, match="--asn1-dir"):
        asn1.load(None)
    with pytest.raises(asn1.Asn1Missing, match="no .asn"):
        asn1.load(tmp_path)
    shutil.copy(asn1_dir() / "TS102894-2v241-CDD.asn", tmp_path)
    with pytest.raises(asn1.Asn1Missing, match="CPM-PDU-Descriptions"):
        asn1.load(tmp_path)
