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
    cfg = ServerConfig(static_map=str(f), static_map_sha256=file_sha256(f))
    assert file_static_map(cfg.static_map, cfg.static_map_sha256, cfg.fusion_config().grid).any()
    f.write_text(POLY.read_text().replace("90.00,90.00", "80.00,80.00"))
    with pytest.raises(ValueError, match="changed"):
        file_static_map(cfg.static_map, cfg.static_map_sha256, cfg.fusion_config().grid)
