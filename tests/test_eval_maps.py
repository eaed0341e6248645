"""cp-eval on generated users'-style maps: each silent failure of an OSM import now fails
loudly (exit 1, one line naming the cause and the flag), the count:N rule, several scenarios
in one call, and the CP trend on the several-km² map (short runs, real SUMO)."""

from __future__ import annotations

import json
import re

import pytest
from helpers.maps import map_cfg

from sim_bridge.evaluate import checks, cli

FAST = ["--noise", "0", "--sensor-model", "paper", "--no-plots", "--no-progress", "--jobs", "1"]


def _run(out, *args):
    rc = cli.main([*args, "--out", str(out), *FAST])
    return rc, json.loads((out / "results.json").read_text())


def _last_line(capsys) -> str:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()][-1]


def test_count_asks_more_vehicles_than_exist(tmp_path, capsys):
    """A signalised crossing with four vehicles: count:6 fails and says how many exist."""
    rc, res = _run(
        tmp_path, "--sumocfg", str(map_cfg("crossing")), "--connected", "count:6", "--duration", "15", "--settle", "5"
    )
    line = _last_line(capsys)
    assert rc == checks.EXIT_DEGENERATE
    m = re.search(r"count:6 asked, but only (\d+) connected vehicles? exists? in the region", line)
    assert m and int(m.group(1)) <= 4, line
    assert "--allow-degenerate" in line and line.count("\n") == 0
    assert res["partial"] and res["problems"][0].startswith("count:")


def test_every_polygon_occluding_now_fails_loudly(tmp_path, capsys):
    """The issue's chain: every polygon an occluder (land use over the roads), the region all
    static, calibration labelling nothing, every score "–" -- a failing exit now, and with
    --allow-degenerate the partial results name each problem."""
    from sim_bridge.evaluate.runner import EvalParams, calibrate_sensor_model
    from sim_bridge.world.region import parse_region
    from sim_bridge.world.sensors import SensorConfig

    cfg = map_cfg("grid")
    lu = next(
        p for p in cfg.with_suffix("").with_suffix(".poly.xml").read_text().split("<poly ") if 'id="residential_1"' in p
    )
    xs = [float(v.split(",")[0]) for v in lu.split('shape="')[1].split('"')[0].split()]
    ys = [float(v.split(",")[1]) for v in lu.split('shape="')[1].split('"')[0].split()]
    # inside the one land-use polygon that no other covers (x below the others' start)
    region = f"{min(xs) + 10:.0f},{min(ys) + 30:.0f},{min(xs) + 70:.0f},{max(ys) - 10:.0f}"
    rc, res = _run(
        tmp_path / "a",
        "--sumocfg",
        str(cfg),
        "--connected",
        "count:3",
        "--duration",
        "8",
        "--occluder-map",
        "all",
        "--region",
        region,
    )
    line = _last_line(capsys)
    assert rc == checks.EXIT_DEGENERATE and line.startswith("cp-eval: empty_aoi:"), line
    assert "--occluder-map" in line and "--allow-degenerate" in line
    # the calibration on the same region labels no cell: both would clip to 0.001
    p = EvalParams(
        sumocfg=cfg,
        duration_s=8.0,
        region=parse_region(region),
        connected="count:3",
        occluder_map="all",
        settle_s=60.0,
        sensor=SensorConfig(range_m=50.0),
        progress=False,
    )
    cal = calibrate_sensor_model(p, duration_s=8.0)
    assert cal["cells"] == [[0, 0], [0, 0]] and cal["p_m1_given_a1"] == 0.001
    assert checks.check_calibration(cal)[0].startswith("calibration: no labelled occupied cells")
    # asked to go on: exit 0, all written, every problem named
    rc, res = _run(
        tmp_path / "b",
        "--sumocfg",
        str(cfg),
        "--connected",
        "count:3",
        "--duration",
        "8",
        "--occluder-map",
        "all",
        "--region",
        region,
        "--allow-degenerate",
        "--configs",
        "ego",
    )
    assert rc == 0
    kinds = {p.split(":")[0] for p in res["problems"]}
    assert {"empty_aoi", "empty_cell"} <= kinds
    assert "–" in (tmp_path / "b" / "table.md").read_text()
    # the same region with the default type map: land use does not occlude, the run is sound
    rc, res = _run(
        tmp_path / "c",
        "--sumocfg",
        str(cfg),
        "--connected",
        "count:3",
        "--duration",
        "8",
        "--region",
        region,
        "--allow-degenerate",
        "--configs",
        "ego",
    )
    assert res["params"]["aoi_cells"] > 1000
    assert not any(p.startswith(("empty_aoi", "zero_fov")) for p in res["problems"])
    assert res["occluders"]["ignored"]["landuse"] == 3


def test_ego_with_zero_fov_for_its_whole_run(tmp_path, capsys):
    """Every polygon occluding, region auto: some ego drives inside land use its whole run."""
    rc, res = _run(
        tmp_path,
        "--sumocfg",
        str(map_cfg("grid")),
        "--connected",
        "count:6",
        "--duration",
        "10",
        "--occluder-map",
        "all",
        "--configs",
        "ego",
    )
    line = _last_line(capsys)
    assert rc == checks.EXIT_DEGENERATE
    assert any(p.startswith("zero_fov: ego ") for p in res["problems"]), res["problems"]
    assert "--allow-degenerate" in line
    assert (tmp_path / "table.md").is_file()  # partial results are written


def test_all_unknown_grid(tmp_path, capsys):
    """An uninformative sensor model leaves every cell at p = 0.5: no longer a silent table."""
    rc = cli.main(
        [
            "--sumocfg",
            str(map_cfg("spider")),
            "--connected",
            "count:3",
            "--duration",
            "8",
            "--out",
            str(tmp_path),
            "--noise",
            "0",
            "--sensor-model",
            "0.5,0.5",
            "--no-plots",
            "--no-progress",
            "--configs",
            "ego",
        ]
    )
    res = json.loads((tmp_path / "results.json").read_text())
    assert rc == checks.EXIT_DEGENERATE
    assert any(p.startswith("all_unknown:") for p in res["problems"]), res["problems"]


def test_whole_network_region_refused_with_the_fix(tmp_path, capsys):
    rc = cli.main(["--sumocfg", str(map_cfg("city")), "--region", "net", "--out", str(tmp_path), *FAST])
    err = capsys.readouterr().err
    assert rc == 2 and "M cells" in err and "--region auto" in err


def test_several_scenarios_one_summary(tmp_path):
    rc = cli.main(
        [
            "--sumocfg",
            str(map_cfg("grid")),
            "--sumocfg",
            str(map_cfg("random")),
            "--connected",
            "count:4",
            "--duration",
            "8",
            "--configs",
            "cp6",
            "--out",
            str(tmp_path),
            *FAST,
        ]
    )
    summary = (tmp_path / "summary.md").read_text()
    assert rc == 0, summary
    for name in ("grid", "random"):
        res = json.loads((tmp_path / name / "results.json").read_text())
        assert res["problems"] == []
        assert re.search(rf"\| {name} \| cp6 \| 4\.0 \|", summary), summary


@pytest.mark.slow
def test_cp_trend_on_the_several_km2_map(tmp_path):
    """The 3.4 km² map, count:6, region auto: memory bounded (printed, recorded), buildings
    occlude and land use does not, coverage and occupied recall rise ego -> cp3 -> cp6."""
    rc, res = _run(
        tmp_path, "--sumocfg", str(map_cfg("city")), "--connected", "count:6", "--duration", "10", "--warmup", "2"
    )
    assert rc == 0, res.get("problems")
    assert res["peak_rss_mb"] < checks.GOAL_RSS_MB
    assert res["occluders"]["occluding"]["buildings"] >= 1 and "landuse" not in res["occluders"]["occluding"]
    assert res["occluders"]["ignored"]["landuse"] == 3
    t = res["table"]
    for m in ("fov", "occ_recall"):
        assert t["ego"]["0"][m] < t["cp3"]["0"][m] < t["cp6"]["0"][m], (m, t)
    n6 = res["agents_per_config"]["cp6"]
    assert n6 == pytest.approx(6.0, abs=0.2)  # count:6 held in the region
    assert f"cp6 ({n6:.1f} agents)" in (tmp_path / "table.md").read_text()
