"""The generated UPER codec (cp_schemas.etsi.fastuper) against asn1tools: byte-identical encodings
and equal decodes on a simulated run's CPMs and on hypothesis-generated values of every CPM
container; it never accepts bits asn1tools rejects; shapes outside its fast path go through
asn1tools, counted by reason in ``EtsiCodec.stats``; hostile datagrams get the same verdict."""

from __future__ import annotations

import asn1tools
import pytest
from helpers.asn1_values import value_of
from helpers.etsi_asn1 import asn1_dir
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cp_bench.etsi import simulated_cpms, synthetic_cpm
from cp_schemas.etsi import asn1
from cp_schemas.etsi.codec import _TYPES, EtsiCodec, EtsiRejected, fast_uper
from cp_schemas.etsi.convert import GeoContext
from cp_schemas.etsi.fastuper import FastUper, Slow
from cp_schemas.geodesy import Origin

CTX = GeoContext(Origin(48.2656, 11.6707, 480.0), utc_offset_ns=1_797_163_200 * 10**9)
CONTAINERS = list(_TYPES.values())  # containerId 1..5
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def spec():
    return asn1.load(asn1_dir())


def _same_decode(fast: FastUper, compiled, name: str, data: bytes):
    """The fast decoder's verdict equals asn1tools' (if the fast path takes the bits at all)."""
    try:
        want = compiled.decode(name, data, check_constraints=True)
    except Exception:
        want = None
    try:
        got = fast.decode(name, data)
    except Exception:
        return want  # declined (Slow) or invalid: the codec asks asn1tools, whose verdict stands
    assert want is not None, f"fast decoder accepted bits asn1tools rejects: {name} {data.hex()}"
    assert got == want
    return want


def test_simulated_run_cpms_are_byte_identical_and_decode_equal(spec) -> None:
    fast, slow = EtsiCodec(spec, CTX), EtsiCodec(spec, CTX, fast=False)
    cpms = simulated_cpms(6.0, seed=7) + [synthetic_cpm(n, seed=n) for n in (0, 1, 30, 60, 120)]
    n_segments = 0
    for cpm in cpms:
        a, b = fast.encode(cpm), slow.encode(cpm)
        assert a == b
        da, db = fast.decode(a), slow.decode(b)
        assert da == db
        assert fast.to_cpm(da, seq=1)[0] == slow.to_cpm(db, seq=1)[0]
        segs, left = fast.encode_segments(cpm)
        assert (segs, left) == slow.encode_segments(cpm)
        for s in segs:
            assert fast.decode(s) == slow.decode(s)
        n_segments += len(segs)
    assert fast.stats.fast_encoded >= len(cpms) + n_segments  # (+ encode_segments' trial encodings)
    assert not fast.stats.asn1tools_encoded and not fast.stats.asn1tools_decoded
    assert fast.stats.fast_decoded == len(cpms) + n_segments
    assert sum(slow.stats.asn1tools_decoded.values()) == len(cpms) + n_segments


@pytest.mark.parametrize("name", CONTAINERS)
def test_generated_values_encode_byte_identical_and_decode_equal(spec, name: str) -> None:
    fast, compiled = fast_uper(spec), spec.compiled
    cap = 6 if name == "PerceivedObjectContainer" else 3

    @SETTINGS
    @given(value_of(compiled.types[name]._type, cap))
    def check(value) -> None:
        data = compiled.encode(name, value, check_types=False)
        assert fast.encode(name, value) == data
        assert fast.decode(name, data) == compiled.decode(name, data, check_constraints=True)

    check()


@pytest.mark.parametrize("name", CONTAINERS)
def test_damaged_bits_get_asn1tools_verdict(spec, name: str) -> None:
    fast, compiled = fast_uper(spec), spec.compiled

    @SETTINGS
    @given(value_of(compiled.types[name]._type, 3), st.lists(st.integers(0, 10**6), min_size=1, max_size=3), st.data())
    def check(value, flips, data) -> None:
        good = bytearray(compiled.encode(name, value, check_types=False))
        for f in flips:
            good[f % len(good)] ^= 1 << (f % 8)
        cut = data.draw(st.integers(0, len(good)))
        _same_decode(fast, compiled, name, bytes(good[:cut]))
        _same_decode(fast, compiled, name, bytes(good))

    check()


def test_random_bytes_get_asn1tools_verdict(spec) -> None:
    fast, compiled = fast_uper(spec), spec.compiled

    @settings(max_examples=300, deadline=None)
    @given(st.sampled_from(CONTAINERS + ["CollectivePerceptionMessage"]), st.binary(max_size=64))
    def check(name, data) -> None:
        _same_decode(fast, compiled, name, data)

    check()


def _rsu_with_extension() -> bytes:
    # OriginatingRsuContainer ::= SEQUENCE { mapReference MapReference OPTIONAL, ... }: extension bit 1,
    # mapReference absent, then one unknown extension addition (normally small length 1, presence 1,
    # open type of 1 octet). asn1tools skips the unknown addition; the fast path declines.
    bits = "1" + "0" + "0000000" + "1" + "00000001" + "10101010"
    bits += "0" * (-len(bits) % 8)
    return int(bits, 2).to_bytes(len(bits) // 8, "big")


def test_extension_additions_go_through_asn1tools_and_are_counted(spec) -> None:
    ext = _rsu_with_extension()
    with pytest.raises(Slow, match="extension: Sequence OriginatingRsuContainer"):
        fast_uper(spec).decode("OriginatingRsuContainer", ext)
    assert spec.compiled.decode("OriginatingRsuContainer", ext, check_constraints=True) == {}
    etsi = EtsiCodec(spec, CTX)
    plain = spec.compiled.decode("CollectivePerceptionMessage", etsi.encode(synthetic_cpm(3)))
    plain["payload"]["cpmContainers"][0] = {"containerId": 2, "containerData": ext}
    datagram = spec.compiled.encode("CollectivePerceptionMessage", plain)
    d = etsi.decode(datagram)
    assert d.containers[2] == {} and len(d.containers[5]["perceivedObjects"]) == 3
    assert etsi.stats.asn1tools_decoded == {"extension: Sequence OriginatingRsuContainer": 1}
    assert etsi.stats.fast_decoded == 0
    assert "asn1tools_decoded={'extension: Sequence OriginatingRsuContainer': 1}" in etsi.stats.line()


def test_values_outside_the_fast_path_encode_through_asn1tools_and_are_counted(spec) -> None:
    etsi = EtsiCodec(spec, CTX)
    obj = spec.compiled.decode("PerceivedObject", spec.compiled.encode("PerceivedObject", _object(spec)))
    crowd = {"numberOfPerceivedObjects": 255, "perceivedObjects": [obj] * 256}  # SIZE (0..255, ...) extended
    with pytest.raises(Slow, match="size: SequenceOf perceivedObjects"):
        fast_uper(spec).encode("PerceivedObjectContainer", crowd)
    data, why = etsi._enc("PerceivedObjectContainer", crowd)
    assert why == "size: SequenceOf perceivedObjects"
    assert data == spec.compiled.encode("PerceivedObjectContainer", crowd)
    assert spec.compiled.decode("PerceivedObjectContainer", data)["perceivedObjects"] == [obj] * 256


def _object(spec) -> dict:
    etsi = EtsiCodec(spec, CTX)
    obj: dict = etsi.decode(etsi.encode(synthetic_cpm(1))).containers[5]["perceivedObjects"][0]
    return obj


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=80), st.sampled_from([b"", b"\x02\x0e", b"\x02\x0e\x00\x00\x00\x01"]))
def test_hostile_datagrams_get_the_same_verdict_with_and_without_the_fast_path(payload: bytes, head: bytes) -> None:
    spec = asn1.load(asn1_dir())
    outcomes = []
    for fast in (True, False):
        try:
            outcomes.append(EtsiCodec(spec, CTX, fast=fast).decode(head + payload))
        except EtsiRejected as e:
            outcomes.append(e.reason)
    assert outcomes[0] == outcomes[1]


def test_generated_codec_comes_from_the_compiled_tree_not_constants(tmp_path) -> None:
    # same ASN.1 with a different range: the generated layout follows it
    text = "T DEFINITIONS AUTOMATIC TAGS ::= BEGIN S ::= SEQUENCE { a INTEGER (0..%d), b BOOLEAN } END"
    for hi in (7, 1000):
        compiled = asn1tools.compile_string(text % hi, "uper")
        fast = FastUper(compiled, ["S"])
        v = {"a": 5, "b": True}
        assert fast.encode("S", v) == compiled.encode("S", v)
        assert fast.decode("S", compiled.encode("S", v)) == v


def test_a_type_the_generator_cannot_take_goes_whole_to_asn1tools(tmp_path) -> None:
    compiled = asn1tools.compile_string(
        "T DEFINITIONS AUTOMATIC TAGS ::= BEGIN S ::= SEQUENCE { a INTEGER (0..7) } U ::= SEQUENCE { b BOOLEAN } END",
        "uper",
    )

    class Sequence:  # looks like a SEQUENCE to the generator, has none of its attributes
        name = "U"

    compiled.types["U"]._type = Sequence()
    fast = FastUper(compiled, ["S", "U"])
    assert fast.encode("S", {"a": 5}) == compiled.encode("S", {"a": 5})  # the other type is unaffected
    assert set(fast.unavailable) == {"U"} and "AttributeError" in fast.unavailable["U"]
    with pytest.raises(Slow, match="no fast code for U"):
        fast.encode("U", {"b": True})
    with pytest.raises(Slow, match="no fast code for U"):
        fast.decode("U", b"\x80")
