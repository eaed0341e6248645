"""Generated users'-style maps (SUMO's netgenerate + randomTrips + polyconvert-style polygons),
the occluder type map, region clipping, --region auto and the count:N rule, on real SUMO."""

from __future__ import annotations

import numpy as np
import pytest
import sumolib
from helpers.maps import map_cfg

from cp_schemas.errors import ConfigurationError
from sim_bridge.world.aoi import net_file_of
from sim_bridge.world.mapgen import MAPS
from sim_bridge.world.occluder_types import OccluderTypeMap, clip_polygon_to_box, load_type_map
from sim_bridge.world.occluders import additional_files, occluders_from_sumocfg, polygons_from_files
from sim_bridge.world.region import RegionTooLarge, auto_region, check_region_cells, parse_region


@pytest.fixture(scope="module")
def maps():
    """Every recipe, generated once per test process into a temp folder."""
    return {name: map_cfg(name) for name in MAPS}


def _bounds(cfg):
    return sumolib.net.readNet(str(net_file_of(cfg))).getBoundary()


def test_generated_maps_look_like_osm_imports(maps):
    for name, cfg in maps.items():
        x0, y0, x1, y1 = _bounds(cfg)
        polys = polygons_from_files(additional_files(cfg))
        types = {p.type for p in polys}
        assert {
            "building",
            "building.yes",
            "landuse.residential",
            "natural.wood",
            "natural.tree_row",
            "amenity.parking",
            "barrier.wall",
        } <= types, (name, types)
        wood = next(p for p in polys if p.type == "natural.wood")
        # the unfilled outline is far larger than the map
        assert not wood.filled and np.ptp(wood.shape[:, 0]) > 2 * (x1 - x0)
        assert all(not p.filled for p in polys if p.type == "natural.tree_row")
    x0, y0, x1, y1 = _bounds(maps["city"])
    assert (x1 - x0) * (y1 - y0) >= 3e6  # several km²
    assert sum(p.type.startswith("building") for p in polygons_from_files(additional_files(maps["city"]))) > 400


def test_default_type_map_buildings_and_walls_occlude_land_use_does_not(maps):
    occ = occluders_from_sumocfg(maps["city"])
    c = occ.classification
    assert set(c.kept) == {"buildings", "walls"}
    assert c.ignored["landuse"] == 3 and c.ignored["natural"] >= 1 and c.ignored["parking"] == 1
    assert c.ignored["lines"] >= 4  # tree rows and the unfilled forest outline
    assert not c.unknown_types
    assert not any(i.startswith(("landuse", "natural", "residential", "amenity")) for i in occ.ids)
    line = c.summary()
    assert line.startswith(f"occluders: {c.kept['buildings']} buildings, {c.kept['walls']} walls; ignored: ")
    assert "3 landuse" in line and "lines" in line
    # the old behaviour, on request: every filled polygon blocks sight
    every = occluders_from_sumocfg(maps["city"], type_map=load_type_map("all"))
    assert len(every) == len(occ) + 6  # + three land use, water, parking, park


def test_user_type_map_file(tmp_path, maps):
    f = tmp_path / "occ.map"
    f.write_text("# mine\nbuilding.house  occlude houses\nlanduse.grass occlude\nbuilding* ignore\n")
    occ = occluders_from_sumocfg(maps["grid"], type_map=load_type_map(f))
    c = occ.classification
    assert set(c.kept) == {"houses", "landuse"} and c.kept["landuse"] == 1
    assert c.ignored["building"] > 0 and "barrier.wall" in c.unknown_types
    assert "unknown (" in c.summary()
    bad = tmp_path / "bad.map"
    bad.write_text("building* block\n")
    with pytest.raises(ConfigurationError, match="bad.map:1"):
        load_type_map(bad)
    with pytest.raises(ConfigurationError, match="not found"):
        load_type_map(tmp_path / "missing.map")
    assert OccluderTypeMap.only_types(["building"]).decide("building").occlude


def test_polygons_larger_than_the_region_are_clipped():
    huge = np.array([[-5000.0, -5000.0], [5000.0, -5000.0], [5000.0, 5000.0], [-5000.0, 5000.0]])
    c = clip_polygon_to_box(huge, (0.0, 0.0, 100.0, 50.0))
    assert c[:, 0].min() == 0 and c[:, 0].max() == 100 and c[:, 1].max() == 50
    tri = np.array([[50.0, -10.0], [60.0, 10.0], [40.0, 10.0]])  # crosses y = 0
    ct = clip_polygon_to_box(tri, (0.0, 0.0, 100.0, 50.0))
    assert (ct[:, 1] >= 0).all() and len(ct) == 4
    assert len(clip_polygon_to_box(huge + 20000.0, (0.0, 0.0, 1.0, 1.0))) == 0


def test_occluders_clipped_to_a_box_match_between_libsumo_and_sumolib(maps):
    from sim_bridge.world.sumo_world import SumoWorld

    box = (100.0, 100.0, 250.0, 250.0)
    files = occluders_from_sumocfg(maps["grid"], box=box)
    with SumoWorld(maps["grid"], seed=1, connected="none", occluder_box=box) as w:
        live = w.occluders
    assert live.ids == files.ids and 0 < len(live) < 40
    assert live.classification.outside > 0
    for p in live.polygons:
        assert p[:, 0].min() >= 100 and p[:, 0].max() <= 250


def test_region_flag_and_memory_bound(maps):
    assert parse_region("auto") == ("auto", 200.0) and parse_region("auto:300") == ("auto", 300.0)
    assert parse_region("1,2,3").radius == 3 and parse_region("0,0,10,20").bbox() == (0, 0, 10, 20)
    with pytest.raises(ConfigurationError, match="--region"):
        parse_region("0,0,-1,5")
    x0, y0, x1, y1 = _bounds(maps["city"])
    with pytest.raises(RegionTooLarge, match="--region auto"):
        check_region_cells((x0, y0, x1, y1), 0.5, 50.0)
    r = auto_region(maps["city"], net_file_of(maps["city"]))
    bx0, by0, bx1, by1 = r.bbox()
    assert bx1 - bx0 == 200 and x0 <= bx0 and bx1 <= x1 + 10
    assert check_region_cells(r.bbox(), 0.5, 50.0) <= 600 * 600


def test_count_keeps_n_connected_in_the_region(maps):
    """count:4 in a region: 4 connected vehicles inside at every step once traffic has
    settled; those that leave are replaced (new station ids), none comes back."""
    from sim_bridge.world.sumo_world import SumoWorld

    cfg = maps["grid"]
    region = auto_region(cfg, net_file_of(cfg), 150.0)
    with SumoWorld(cfg, seed=3, connected="count:4", count_region=region) as w:
        w.step(300)
        inside, stations, owner = [], set(), {}
        for _ in range(200):
            v = w.step()
            c = v["connected"]
            inside.append(int(np.count_nonzero(c & region.contains(v["x"], v["y"]))))
            assert not (c & ~region.contains(v["x"], v["y"])).any()  # left: no longer connected
            for vid, sid in zip(v["id"][c], v["station_id"][c]):
                assert owner.setdefault(int(sid), str(vid)) == str(vid)  # a station is one vehicle
            stations |= {int(s) for s in v["station_id"][c]}
    assert min(inside) == 4 and max(inside) == 4
    assert len(stations) > 4  # replacements happened


def test_demo_runs_on_a_generated_map(tmp_path):
    """cp-demo --sumocfg: the live chain (router, cp-sim with count:3 in the region after a
    settle, three cp-agent processes, cp-fusion centred on the region) on a generated map."""
    import json
    import subprocess

    from conftest import console

    r = subprocess.run(
        [
            console("cp-demo"),
            "--sumocfg",
            str(map_cfg("spider")),
            "--agents",
            "3",
            "--duration",
            "8",
            "--no-record",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["agents_seen"] == 3 and s["grids"] > 20
    assert 0.0 < s["fov_coverage"] <= 1.0 and s["occ_recall"] > 0.3
    assert "of the spider region's road surface" in r.stdout


def test_evaluation_world_holds_no_per_step_grid(maps):
    """On the 3.4 km² map: truth is rasterised per frame (a few cached), vehicle rows and
    occluders are cut to the region's box, the fusion grid covers the region only."""
    from sim_bridge.evaluate.runner import EvalParams, simulate
    from sim_bridge.world.region import keep_box
    from sim_bridge.world.sensors import SensorConfig
    from sim_bridge.world.truth import TruthFrames

    cfg = maps["city"]
    region = auto_region(cfg, net_file_of(cfg))
    p = EvalParams(
        sumocfg=cfg,
        duration_s=2.0,
        region=region,
        connected="count:6",
        settle_s=30.0,
        sensor=SensorConfig(range_m=50.0),
        progress=False,
    )
    world = simulate(p)
    assert isinstance(world.truth, TruthFrames)
    for k in range(len(world.tables)):
        assert world.truth[k].shape == world.aoi.shape
    assert len(world.truth._cache) <= world.truth.keep
    assert world.spec.width * world.spec.height <= 600 * 600
    x0, y0, x1, y1 = keep_box(region, 50.0)
    for t in world.tables:
        assert ((t["x"] >= x0) & (t["x"] <= x1)).all() and ((t["y"] >= y0) & (t["y"] <= y1)).all()
    assert 0 < len(world.occluders) < 200  # of 1116 on the whole map


def _tables_with_a_parked_car(cfg, region, box, read_box):
    """300 steps of ``cfg`` (count:4 in ``region``) with one car parked off the road inside
    ``box`` for 10 s, its tables cut to ``box``."""
    from sim_bridge.world.region import crop_rows
    from sim_bridge.world.sumo_world import SumoWorld

    with SumoWorld(cfg, seed=3, connected="count:4", count_region=region, read_box=read_box) as w:
        tr = w.traci
        w.step(100)
        x0, y0, x1, y1 = region.bbox()
        edge = next(
            e
            for e in sorted(tr.edge.getIDList())
            if not e.startswith(":")
            and x0 < np.mean([p[0] for p in tr.lane.getShape(f"{e}_0")]) < x1
            and y0 < np.mean([p[1] for p in tr.lane.getShape(f"{e}_0")]) < y1
        )
        tr.route.add("park_route", [edge])
        tr.vehicle.add("parker", "park_route", depart="now")
        tr.vehicle.setStop("parker", edge, pos=tr.lane.getLength(f"{edge}_0") * 0.8, duration=10.0, flags=1)
        return [crop_rows(w.step(), box) for _ in range(300)]


def test_reading_only_the_box_gives_the_same_tables(maps):
    """SumoWorld(read_box=...) (SUMO asked only for the vehicles near the box, and one by one
    for those off the lanes) gives exactly the rows, values and count:N choices of reading
    every vehicle and cutting to the box, a car parked off the road inside included."""
    from sim_bridge.world.region import keep_box

    cfg = maps["grid"]
    region = auto_region(cfg, net_file_of(cfg), 150.0)
    box = keep_box(region, 30.0)
    every = _tables_with_a_parked_car(cfg, region, box, None)
    near = _tables_with_a_parked_car(cfg, region, box, box)
    parked = [t for t in every if "parker" in t["id"].tolist()]
    assert len(parked) > 100 and any(t["speed"][t["id"] == "parker"][0] == 0.0 for t in parked)
    assert len(every) == len(near) and sum(map(len, every)) > 1000
    for a, b in zip(every, near):
        assert a.dtype == b.dtype and len(a) == len(b)
        for f in a.dtype.names:
            assert np.array_equal(a[f], b[f]), f
