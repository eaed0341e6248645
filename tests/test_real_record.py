"""Real-vehicle record format v1: units, frames, stamps, WGS84 conversion, GNSS gate (no bus)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cp_agent.real import Origin, record_to_view, validate_record
from cp_agent.real.geo import E2, A
from cp_agent.real.intake import GateConfig, PlausibilityGate
from cp_agent.real.synth import DEFAULT_ORIGIN, local_track, to_wgs84
from cp_schemas import codec, models

DATA = Path(__file__).parent / "data"


def _lines(name: str) -> list[str]:
    return [ln for ln in (DATA / name).read_text().splitlines() if ln.strip()]


def _leaves(x: object, path: str = "") -> dict[str, object]:
    """Every scalar of a JSON value by its path, so two traces compare leaf by leaf."""
    if isinstance(x, dict):
        return {k: v for key, val in x.items() for k, v in _leaves(val, f"{path}.{key}").items()}
    if isinstance(x, list):
        return {k: v for i, val in enumerate(x) for k, v in _leaves(val, f"{path}[{i}]").items()}
    return {path: x}


def _same_trace(shipped: list, generated: list) -> None:
    """Equal keys, strings and integers; floats equal to 1e-12 relative. The WGS84 trace goes
    through trigonometry whose last bit differs between numpy builds and CPUs (75.4156754383582
    against 75.41567543835819 degrees): that is not a change of the trace."""
    a, b = _leaves(shipped), _leaves(json.loads(json.dumps(generated)))
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], float) or isinstance(b[k], float):
            assert a[k] == pytest.approx(b[k], rel=1e-12, abs=1e-12), k
        else:
            assert a[k] == b[k], k


def test_shipped_traces_match_the_generator():
    recs = local_track()
    _same_trace([json.loads(x) for x in _lines("real_trace_local.ndjson")], recs)
    _same_trace([json.loads(x) for x in _lines("real_trace.ndjson")], to_wgs84(recs))


def test_wgs84_trace_converts_within_centimetres_of_the_known_local_track():
    local = [record_to_view(validate_record(x), 1, DEFAULT_ORIGIN) for x in _lines("real_trace_local.ndjson")]
    wgs = [record_to_view(validate_record(x), 1, DEFAULT_ORIGIN) for x in _lines("real_trace.ndjson")]
    assert len(local) == len(wgs) == 30
    worst = worst_yaw = worst_v = 0.0
    for a, b in zip(local, wgs):
        assert a.time_ns == b.time_ns  # ISO-8601 stamps parse to the same ns
        for p, q in [(a.ego, b.ego), *zip(a.objects, b.objects)]:
            worst = max(worst, math.hypot(p.x - q.x, p.y - q.y))
            worst_yaw = max(worst_yaw, abs(math.remainder(p.yaw - q.yaw, 2 * math.pi)))
            worst_v = max(worst_v, math.hypot(p.vx - q.vx, p.vy - q.vy))
    assert worst < 0.01 and worst_yaw < 1e-6 and worst_v < 1e-3, (worst, worst_yaw, worst_v)
    assert math.hypot(wgs[0].ego.x, wgs[0].ego.y) == pytest.approx(22.0, abs=0.01)


def test_local_enu_agrees_with_an_independent_small_area_formula():
    """Within 100 m, x = dlon·(N+h)·cos(lat0) and y = dlat·(M+h) are good to ~2 mm."""
    o = Origin(48.2656, 11.6707, 480.0)
    lat0 = math.radians(o.lat)
    n = A / math.sqrt(1 - E2 * math.sin(lat0) ** 2)
    m = A * (1 - E2) / (1 - E2 * math.sin(lat0) ** 2) ** 1.5
    rng = np.random.default_rng(1)
    for dlat, dlon in rng.uniform(-8e-4, 8e-4, size=(20, 2)):
        x, y = o.to_local(o.lat + dlat, o.lon + dlon)
        assert x == pytest.approx(math.radians(dlon) * (n + o.alt) * math.cos(lat0), abs=0.005)
        assert y == pytest.approx(math.radians(dlat) * (m + o.alt), abs=0.005)
    # and 2 km away the round trip is still exact
    lat, lon, h = o.to_geodetic(1500.0, -1300.0)
    assert o.to_local(lat, lon, h) == pytest.approx((1500.0, -1300.0), abs=1e-6)


GOOD = {
    "v": 1,
    "stamp": "2026-12-13T12:00:00.123456789Z",
    "frame": "wgs84",
    "ego": {"lat": 48.2655, "lon": 11.6708, "heading_deg": 90.0, "speed": 8.0},
    "objects": [{"id": 3, "lat": 48.2657, "lon": 11.6709, "class": "car", "confidence": 0.8}],
}


def _with(path: str, value, base=GOOD) -> dict:
    d = json.loads(json.dumps(base))
    *head, last = path.split(".")
    cur = d
    for k in head:
        cur = cur[int(k)] if k.isdigit() else cur[k]
    if value is KeyError:
        cur.pop(last)
    else:
        cur[last] = value
    return d


def test_good_record_and_stamp_forms():
    r = validate_record(GOOD)
    assert r.stamp_ns == 1_797_163_200_123_456_789
    assert validate_record(_with("stamp", 1_797_163_200_123_456_789)).stamp_ns == r.stamp_ns
    assert validate_record(_with("stamp", "2026-12-13T13:00:00.123456789+01:00")).stamp_ns == r.stamp_ns
    v = record_to_view(r, 9, DEFAULT_ORIGIN)
    assert v.source == models.SourceKind.REAL and v.station_id == 9 and v.time_ns == r.stamp_ns
    assert v.ego.yaw == pytest.approx(0.0, abs=1e-4) and v.ego.vx == pytest.approx(8.0, abs=1e-3)
    assert v.objects[0].classification == models.ObjectClass.VEHICLE


@pytest.mark.parametrize(
    "path,value,reason,words",
    [
        ("ego.heading_deg", KeyError, "missing_field", "needs yaw"),
        ("ego.yaw", 1.0, "ambiguous", "both yaw and heading_deg"),
        ("ego.speed", 30.6 * 3.6, "wrong_units", "km/h"),
        ("ego.lat", 4815.93, "wrong_units", "decimal degrees"),
        ("ego.lon", 1167070000, "wrong_units", "decimal degrees"),
        ("ego.x", 3.0, "wrong_frame", "frame is 'wgs84' but ego has local x"),
        ("ego.yaw_rate", 20.0, "wrong_units", "deg/s"),
        ("ego.length", 460.0, "wrong_units", "centimetres"),
        ("stamp", 1_797_163_200, "wrong_units", "looks like seconds"),
        ("stamp", 1_797_163_200_123, "wrong_units", "looks like milliseconds"),
        ("stamp", 1797163200.5, "wrong_units", "float"),
        ("stamp", "2026-12-13T12:00:00", "bad_stamp", "no time zone"),
        ("v", 2, "wrong_version", "v=2"),
        ("objects.0.confidence", 80, "wrong_units", "percent"),
        ("objects.0.class", "spaceship", "bad_enum", "spaceship"),
        ("objects.0.x", 1.0, "wrong_frame", "local x"),
        ("surprise", 1, "unknown_field", ""),
    ],
)
def test_wrong_units_and_frames_are_rejected_with_a_clear_message(path, value, reason, words):
    with pytest.raises(codec.Rejected) as ei:
        validate_record(_with(path, value))
    assert ei.value.reason == reason, ei.value
    assert words in str(ei.value)


def test_yaw_in_degrees_in_the_local_frame():
    rec = {
        "v": 1,
        "stamp": 1_797_163_200_000_000_000,
        "frame": "local",
        "ego": {"x": 1.0, "y": 2.0, "yaw": 45.0, "speed": 3.0},
    }
    with pytest.raises(codec.Rejected, match="degrees"):
        validate_record(rec)
    rec["ego"] = {"x": 4.8e6, "y": 2.0, "yaw": 0.5}
    with pytest.raises(codec.Rejected, match="UTM"):
        validate_record(rec)
    rec["ego"] = {"lat": 48.0, "lon": 11.0, "yaw": 0.5}
    with pytest.raises(codec.Rejected, match="frame is 'local'"):
        validate_record(rec)


def test_malformed_json():
    for bad, reason in [
        (b"not json", "malformed_json"),
        (b'{"v":1,"stamp":', "truncated_json"),
        (b"[1,2]", "wrong_type"),
    ]:
        with pytest.raises(codec.Rejected) as ei:
            validate_record(bad)
        assert ei.value.reason == reason


def test_gnss_gate_rejects_a_500_m_jump_and_reacquires_after_n_consistent_fixes():
    g = PlausibilityGate(GateConfig(gate_m=10.0, slack_mps=5.0, reacquire=5))
    t = 0
    assert g.check(t, 0.0, 0.0, 10.0, 0.0)[0] == "ok"
    for i in range(1, 5):
        assert g.check(i * 100_000_000, i * 1.0, 0.0, 10.0, 0.0)[0] == "ok"
    verdict, d = g.check(500_000_000, 505.0, 0.0, 10.0, 0.0)
    assert verdict == "jump" and d == pytest.approx(500.0, abs=1.0)
    assert g.check(600_000_000, 6.0, 0.0, 10.0, 0.0)[0] == "ok"  # a one-off outlier: old track goes on
    # a lasting jump (the old track was wrong): accepted after 5 consistent fixes
    out = [g.check((7 + i) * 100_000_000, 500.0 + i, 0.0, 10.0, 0.0)[0] for i in range(6)]
    assert out == ["jump", "jump", "jump", "jump", "reacquired", "ok"]


def test_vectorised_object_conversion_equals_the_per_object_one():
    from cp_agent.real.convert import _objects_wgs84, _pose_to_local

    base = json.loads(_lines("real_trace.ndjson")[0])
    o = base["objects"][0]
    rng = np.random.default_rng(3)
    objs = []
    for i in range(40):
        d = dict(o, id=i, lat=o["lat"] + rng.uniform(-1e-3, 1e-3), lon=o["lon"] + rng.uniform(-1e-3, 1e-3))
        k = i % 4
        if k == 1:
            d.pop("heading_deg")
            d["yaw"] = float(rng.uniform(-3, 3))
        elif k == 2:
            d.pop("heading_deg"), d.pop("vx"), d.pop("vy")
            d["speed"] = 3.0
        elif k == 3:
            d.pop("heading_deg")
            d["alt"] = 500.0
        objs.append(d)
    rec = validate_record({**base, "objects": objs})
    a = [_pose_to_local(x, "wgs84", DEFAULT_ORIGIN) for x in rec.objects]
    b = _objects_wgs84(rec.objects, DEFAULT_ORIGIN)
    assert np.allclose(np.array(a), np.array(b), atol=1e-9, rtol=0)
