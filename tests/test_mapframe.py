"""The geo-referenced wire: cp-sim publishes the scenario's WGS84 origin on cp/<s>/map, retained
(a late joiner's query is answered), and cp-record writes it into the MCAP log."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from conftest import ROOT, console

from cp_schemas import codec, keys, map_service, mapframe, models
from cp_schemas.bus import Bus, BusConfig
from sim_bridge.mcap_io import reader

SCEN = "geo"
CFG = ROOT / "scenarios/roundabout/roundabout.sumocfg"


def test_map_frame_is_retained_on_the_bus_and_recorded(router: str, procs, tmp_path: Path) -> None:
    common = ["--scenario", SCEN, "--connect", router, "--mode", "client"]
    log = tmp_path / "run.mcap"
    rec = procs.start(console("cp-record"), *common, "--out", str(log), name="rec")
    time.sleep(1.0)
    sim = procs.start(
        console("cp-sim"),
        *common,
        "--sumocfg",
        str(CFG),
        "--pace",
        "realtime",
        "--duration",
        "4",
        "--connected",
        "none",
        "--truth-grid-every",
        "0",
        name="sim",
    )
    late = None
    with Bus(BusConfig(mode="client", connect=[router])) as bus:
        deadline = time.monotonic() + 30
        while late is None and time.monotonic() < deadline and sim.poll() is None:
            time.sleep(0.5)
            late = map_service.fetch(bus, SCEN, timeout_s=0.5)  # joins after cp-sim published
    assert sim.wait(timeout=60) == 0, procs.output(sim)
    rec.terminate()
    rec.wait(timeout=10)
    assert late is not None, procs.output(sim)
    assert (late.origin.lat, late.origin.lon, late.origin.alt) == (48.2656, 11.6707, 480.0)
    assert late.origin_source == "scenario" and late.scenario == SCEN
    assert late.utc_offset_ns == 0  # real time x1: the run's stamps already are UTC
    recorded = [m for k, m, _, _ in reader.iter_models(log, [keys.map_frame(SCEN)])]
    assert recorded and all(isinstance(m, mapframe.MapFrame) for m in recorded)
    assert recorded[0] == late
    assert len(recorded) >= 2  # re-published every second: any recording of a run holds it


def test_origin_flag_wins_and_bad_origins_are_refused(tmp_path: Path) -> None:
    f = mapframe.resolve(SCEN, CFG, "52.5,13.4,34")
    assert f is not None and f.origin_source == "cli" and f.origin.lat == 52.5
    assert mapframe.resolve(SCEN, CFG, None).origin_source == "scenario"
    other = tmp_path / "x.sumocfg"
    other.write_text("<configuration/>")
    assert mapframe.resolve(SCEN, other, None) is None  # cp-sim warns and names --origin
    (tmp_path / "origin.json").write_text('{"lat": 123, "lon": 0}')
    with pytest.raises(ValueError, match="origin.json"):
        mapframe.resolve(SCEN, other, None)
    with pytest.raises(ValueError, match="LAT,LON"):
        mapframe.parse_origin("48.1")


def test_map_key_is_part_of_the_layout_and_versioned() -> None:
    k = keys.map_frame(SCEN)
    assert k == "cp/geo/map" and keys.model_for_key(k) is mapframe.MapFrame
    frame = mapframe.MapFrame(scenario=SCEN, origin=mapframe.GeoPoint(lat=1, lon=2), origin_source="cli")
    assert codec.decode_for_key(k, codec.encode(frame)) == frame
    with pytest.raises(codec.Rejected):
        codec.decode_for_key(
            k,
            codec.encode(frame).replace(
                f'"protocol_version":{models.PROTOCOL_VERSION}'.encode(), b'"protocol_version":1'
            ),
        )
