"""--static-map FILE: SUMO polygon files and GeoJSON give the same occluder grid; bad files fail loudly."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ROOT

from cp_fusion_server.adapters import grid_spec_for
from cp_fusion_server.config import ServerConfig
from cp_fusion_server.options import file_static_map
from cp_fusion_server.static_maps import file_sha256, read_polygons, static_map_from_file

POLY = ROOT / "scenarios/roundabout/roundabout.poly.xml"
SPEC = grid_spec_for(0.0, 0.0, 400, 0.5)


def test_sumo_polygons_and_geojson_give_one_grid(tmp_path):
    polys = read_polygons(POLY)
    assert len(polys) >= 5  # four buildings and the island
    gj = tmp_path / "occ.geojson"
    gj.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [p.tolist()]}} for p in polys
                ],
            }
        )
    )
    a = static_map_from_file(SPEC, POLY)
    b = static_map_from_file(SPEC, gj)
    assert a.any() and np.array_equal(a, b)
    r, c = SPEC.world_to_cell(50.0, 50.0)  # inside building_NE
    assert a[int(r), int(c)]


def test_bad_static_map_files_are_refused(tmp_path):
    (tmp_path / "empty.json").write_text('{"type": "FeatureCollection", "features": []}')
    (tmp_path / "junk.xml").write_text("<additional><poly")
    (tmp_path / "far.geojson").write_text(
        json.dumps({"type": "Polygon", "coordinates": [[[1e5, 1e5], [1e5 + 10, 1e5], [1e5, 1e5 + 10]]]})
    )
    for name, msg in (("empty.json", "no polygon"), ("junk.xml", "neither"), ("far.geojson", "no polygon covers")):
        with pytest.raises(ValueError, match=msg):
            static_map_from_file(SPEC, tmp_path / name)


def test_a_changed_static_map_file_is_detected(tmp_path):
    f = tmp_path / "occ.poly.xml"
    f.write_text(POLY.read_text())
    cfg = ServerConfig(region={"static_map": str(f), "static_map_sha256": file_sha256(f)})
    assert file_static_map(cfg.region.static_map, cfg.region.static_map_sha256, cfg.fusion_config().grid).any()
    f.write_text(POLY.read_text().replace("90.00,90.00", "80.00,80.00"))
    with pytest.raises(ValueError, match="changed"):
        file_static_map(cfg.region.static_map, cfg.region.static_map_sha256, cfg.fusion_config().grid)


def test_overlapping_buildings_are_filled_whole(tmp_path):
    """Buildings in users' polygon files overlap (two sharing a wall strip, a building part
    drawn inside its building): every cell inside any of them occludes, overlaps included, on
    both ways a polygon file is read (cp-fusion --static-map and the evaluation's occluders)."""
    from helpers.maps import map_cfg

    from cp_schemas.geometry.grid import GridSpec
    from cp_schemas.geometry.polygons import rasterize_polygons
    from sim_bridge.world.occluders import occluders_from_files
    from sim_bridge.world.truth import occluder_grid

    text = map_cfg("grid").with_suffix("").with_suffix(".poly.xml").read_text()
    first = next(p for p in text.split("<poly ")[1:] if 'type="building' in p)  # one generated building
    pts = np.array([[float(v) for v in xy.split(",")] for xy in first.split('shape="')[1].split('"')[0].split()])
    size = pts.max(axis=0) - pts.min(axis=0)
    polys = {"a": pts, "b": pts + 0.5 * size, "c": pts.mean(axis=0) + 0.4 * (pts - pts.mean(axis=0))}
    lines = [
        f'    <poly id="{k}" type="building.yes" color="0.6,0.4,0.3" fill="1" layer="-1" '
        f'shape="{" ".join(f"{x:.2f},{y:.2f}" for x, y in p)}"/>'
        for k, p in polys.items()
    ]
    f = tmp_path / "overlap.poly.xml"
    f.write_text("<additional>\n" + "\n".join(lines) + "\n</additional>\n")
    lo, hi = pts.min(axis=0) - 20.0, pts.max(axis=0) + size + 20.0
    spec = GridSpec.from_region(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]), 0.5)
    alone = {k: rasterize_polygons(spec, [p]).astype(bool) for k, p in polys.items()}
    union = alone["a"] | alone["b"] | alone["c"]
    assert (alone["a"] & alone["b"]).sum() > 50 and (alone["a"] & alone["c"]).sum() > 50  # real overlaps
    fusion_map = static_map_from_file(spec, f)
    occ = occluders_from_files([f])
    assert len(occ) == 3
    evaluation_map = occluder_grid(occ.polygons, spec).astype(bool)
    for grid in (fusion_map, evaluation_map):
        assert np.array_equal(grid, union), int((union & ~grid).sum())
