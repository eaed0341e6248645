"""Property-based fuzzing (hypothesis) of every decoder and file reader: whatever the bytes,
a decoder returns a valid model or raises ``codec.Rejected``; a file reader reports damage
and never raises; the fusion core steps on any valid (however extreme) CPM."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np
from helpers import samples
from helpers.fuzz import paths
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_mcap_files import write_sample_log

from cp_agent.real.intake import Intake
from cp_agent.real.record import validate_record
from cp_fusion_server import adapters
from cp_fusion_server.core.pipeline import FusionCore
from cp_fusion_server.presets import paper_config
from cp_schemas import codec, models
from sim_bridge.mcap_io import reader

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
MODELS = list(samples.ALL.items())
JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats(allow_nan=True) | st.text(max_size=20),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=5), c, max_size=4),
    max_leaves=10,
)
MODEL_FOR = {name: type(make()) for name, make in MODELS}


def _decodes_or_rejects(model, payload: bytes) -> None:
    try:
        msg = codec.decode(model, payload)
    except codec.Rejected as rej:
        assert rej.reason and isinstance(rej.label, str)
        return
    again = codec.decode(model, codec.encode(msg))  # what was accepted re-encodes to the same model
    assert again == msg


@FAST
@given(kind=st.sampled_from(sorted(MODEL_FOR)), data=st.binary(max_size=3000))
def test_any_bytes_decode_or_are_rejected(kind, data):
    _decodes_or_rejects(MODEL_FOR[kind], data)


@FAST
@given(kind=st.sampled_from(sorted(MODEL_FOR)), data=st.data())
def test_mutated_valid_payloads_decode_or_are_rejected(kind, data):
    payload = bytearray(codec.encode(samples.ALL[kind]()))
    op = data.draw(st.sampled_from(["flip", "cut", "insert"]))
    i = data.draw(st.integers(0, len(payload) - 1))
    if op == "flip":
        payload[i] = data.draw(st.integers(0, 255))
    elif op == "cut":
        del payload[i:]
    else:
        payload[i:i] = data.draw(st.binary(min_size=1, max_size=20))
    _decodes_or_rejects(MODEL_FOR[kind], bytes(payload))


@FAST
@given(kind=st.sampled_from(["cpm", "view", "reliability", "truth", "clock"]), data=st.data())
def test_any_json_value_in_any_field_decodes_or_is_rejected(kind, data):
    doc = json.loads(codec.encode(samples.ALL[kind]()))
    path = data.draw(st.sampled_from(list(paths(doc, per_list=3))))
    target = doc
    for p in path[:-1]:
        target = target[p]
    target[path[-1]] = data.draw(JSON)
    _decodes_or_rejects(MODEL_FOR[kind], json.dumps(doc, allow_nan=True).encode())


@FAST
@given(data=st.one_of(st.binary(max_size=2000), JSON.map(lambda v: json.dumps(v, allow_nan=True).encode())))
def test_real_vehicle_records_are_parsed_or_rejected_and_the_intake_never_raises(data):
    try:
        validate_record(data)
    except codec.Rejected:
        pass
    intake = Intake(7, None, logging.getLogger("fuzz"))
    assert intake.accept(data) is None or intake.accepted == 1
    assert intake.accept_cpm(data) is None or intake.accepted >= 1


def _good_log() -> tuple[bytes, int]:
    """One small valid log (bytes, message count), made once: every example mutates the same file."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "good.mcap"
        write_sample_log(path, n=3)
        return path.read_bytes(), sum(c.count for c in reader.info(path).channels.values())


GOOD_LOG, GOOD_COUNT = _good_log()


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(
    ops=st.lists(
        st.tuples(
            st.sampled_from(["flip", "cut", "garbage"]),
            st.floats(0.0, 1.0),
            st.integers(0, 7),
            st.binary(min_size=1, max_size=64),
        ),
        min_size=1,
        max_size=4,
    )
)
def test_file_readers_report_damage_and_never_raise(tmp_path_factory, ops):
    tmp = tmp_path_factory.mktemp("mcapfuzz")
    blob = bytearray(GOOD_LOG)
    for op, where, bit, junk in ops:
        i = int(where * max(len(blob) - 1, 0))
        if op == "flip" and blob:
            blob[i] ^= 1 << bit
        elif op == "cut":
            del blob[i:]
        else:
            blob[i:i] = junk
    bad = tmp / "bad.mcap"
    bad.write_bytes(bytes(blob))
    li = reader.info(bad)
    checked, errors, res = reader.validate(bad)
    assert res.complete or res.error  # a damaged file says so
    fixed = tmp / "fixed.mcap"
    rep = reader.recover(bad, fixed)
    assert reader.info(fixed).stream.complete  # whatever was salvaged is a proper file
    assert rep.messages <= GOOD_COUNT + 8
    assert li.stream.file_bytes == len(blob)


COORD = st.floats(-models.COORD, models.COORD, allow_nan=False)
SMALL = st.floats(0.0, 100.0, allow_nan=False)


@st.composite
def extreme_cpm(draw, sid: int) -> models.CPM:
    objects = [
        models.PerceivedObject(
            object_id=i,
            x=draw(COORD),
            y=draw(COORD),
            length=draw(SMALL),
            width=draw(SMALL),
            yaw=draw(st.floats(-6.28, 6.28)),
            vx=draw(st.floats(-120, 120)),
            existence_confidence=draw(st.floats(0, 1)),
        )
        for i in range(draw(st.integers(0, 6)))
    ]
    ov = models.OriginatingVehicle(
        x=draw(st.one_of(COORD, st.floats(-30, 30))),
        y=draw(st.floats(-30, 30)),
        yaw=draw(st.floats(-6.28, 6.28)),
        vx=draw(st.floats(-120, 120)),
        yaw_rate=draw(st.floats(-20, 20)),
        x_std=draw(st.floats(0, 1000)),
        y_std=draw(st.floats(0, 1000)),
        yaw_std=draw(st.floats(0, 6.28)),
        length=draw(SMALL),
        width=draw(SMALL),
    )
    sensors = [
        models.SensorInfo(
            fov_deg=draw(st.floats(0.001, 360)),
            range_m=draw(st.floats(0.001, 1000)),
            mount_x=draw(st.floats(-50, 50)),
            mount_yaw=draw(st.floats(-6.28, 6.28)),
        )
        for _ in range(draw(st.integers(1, 3)))
    ]
    t = draw(st.integers(0, 2**62))
    return models.CPM(
        header=models.Header(station_id=sid, generation_time_ns=t, seq=draw(st.integers(0, 2**32 - 1))),
        originating_vehicle=ov,
        sensors=sensors,
        objects=objects,
    )


CORE = FusionCore(
    paper_config(
        grid=adapters.grid_spec_for(0.0, 0.0, 48, 1.0),
        trust_weighting=True,
        tracking_mode="predict",
        latency_compensation=True,
    )
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cpms=st.lists(st.integers(1, 4).flatmap(extreme_cpm), min_size=1, max_size=3), t=st.integers(0, 2**62))
def test_the_core_steps_on_any_valid_cpm_however_extreme(cpms, t):
    out = CORE.step(t, [adapters.agent_input(c) for c in cpms])
    assert out.probability.shape == (48, 48) and np.isfinite(out.probability).all()
    assert 0.0 <= out.uncertain_fraction <= 1.0 and not math.isnan(out.uncertain_fraction)
    for r in out.reports:
        adapters.agent_reliability(r)  # the report for it can be built (and so published)


def test_the_shipped_trace_files_still_parse():
    data = Path(__file__).parent / "data"
    for f in data.glob("*.ndjson"):
        for line in f.read_bytes().splitlines()[:5]:
            try:
                validate_record(line)
            except codec.Rejected as rej:
                raise AssertionError(f"{f.name}: {rej}") from None


def test_a_years_old_stamp_with_latency_compensation_does_not_break_the_step():
    """Found by the property above: latency compensation moved a 13 m/s agent by 5 years of
    driving (2^31 cells) and the FoV window overflowed int32 inside the step."""
    core = FusionCore(paper_config(grid=adapters.grid_spec_for(0.0, 0.0, 48, 1.0), latency_compensation=True))
    c = models.CPM(
        header=models.Header(station_id=1, generation_time_ns=0, seq=0),
        originating_vehicle=models.OriginatingVehicle(x=0.0, y=0.0, vx=13.0),
        sensors=[models.SensorInfo(fov_deg=360.0, range_m=10.0)],
    )
    out = core.step(165_191_048_076_754_928, [adapters.agent_input(c)])
    assert abs(out.poses[0][0]) <= 13.0 * core.config.particles.max_gap_s + 1.0  # compensated at most the gap limit
