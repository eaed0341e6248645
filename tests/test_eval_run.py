"""cp-eval end to end on real SUMO (short runs): results.json layout and the coverage trend,
and the --mcap path on a real MCAP log written with the project's writer."""

import json

import numpy as np

from sim_bridge.evaluate import cli
from sim_bridge.evaluate.metrics import METRICS


def _check_table(table, noises):
    assert set(table) == {"ego", "cp3", "cp6"}
    for cfg in table:
        assert set(table[cfg]) == set(noises)
        for n in noises:
            cell = table[cfg][n]
            for m in METRICS:
                assert m in cell
                assert cell[m] is not None and 0.0 <= cell[m] <= 1.0, (cfg, n, m, cell[m])


def test_quick_evaluation(tmp_path):
    out = tmp_path / "q"
    rc = cli.main(["--quick", "--duration", "20", "--out", str(out), "--jobs", "2", "--no-progress"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    _check_table(res["table"], ["0", "2"])
    n_egos = len(res["params"]["egos"])
    assert n_egos == 6
    assert res["evaluations"] == n_egos * 3 * 2
    for n in ("0", "2"):
        assert res["table"]["cp6"][n]["fov"] > res["table"]["ego"][n]["fov"]
    assert res["table"]["cp6"]["0"]["fov"] > res["table"]["cp3"]["0"]["fov"]
    # cp3 partners: two others, reproducible rule recorded
    for ego, partners in res["params"]["cp3_partners"].items():
        assert len(partners) == 2 and int(ego) not in partners
    for f in (
        "table.md",
        "metrics_vs_noise.png",
        "coverage_over_time.png",
        "snapshot_ego.png",
        "snapshot_cp3.png",
        "snapshot_cp6.png",
    ):
        assert (out / f).stat().st_size > 0, f
    # the table names the agents actually fused (six connected vehicles, present nearly all the run)
    n6 = res["agents_per_config"]["cp6"]
    assert 5.5 <= n6 <= 6.0 and res["agents_per_config"]["ego"] == 1.0
    assert f"cp6 ({n6:.1f} agents)" in (out / "table.md").read_text()


def test_mcap_log_evaluation(tmp_path):
    from cp_agent.generation import cpm_from_view
    from cp_schemas import codec, keys
    from sim_bridge.mcap_io.writer import LogWriter
    from sim_bridge.world import wire
    from sim_bridge.world.sensors import SensorConfig, SensorScene, VirtualSensor
    from sim_bridge.world.sumo_world import SumoWorld, scenario_sumocfg

    log = tmp_path / "run.mcap"
    w = SumoWorld(scenario_sumocfg("roundabout"), seed=7)
    occ = wire.occluder_models(w.occluders)
    sensors = {}
    seq = 0
    with LogWriter(log, visuals=False) as lw:
        for step in range(150):  # 15 s
            v = w.step()
            t = w.time_ns
            lw.record(keys.truth("roundabout"), codec.encode(wire.ground_truth(v, t, step, occ)), t)
            scene = SensorScene(v)
            for i in np.flatnonzero(v["connected"]):
                s = int(v["station_id"][i])
                vs = sensors.setdefault(s, VirtualSensor(s, SensorConfig(range_m=30.0, loc_std=0.5), seed=7))
                view = wire.agent_view(vs.observe(scene, int(i), w.occluders, time_ns=t))
                seq += 1
                cpm = cpm_from_view(view, seq=seq, generation_time_ns=t, include_sensors=step % 10 == 0)
                lw.record(keys.cpm("roundabout", s), codec.encode(cpm), t + 20_000_000)
    w.close()
    out = tmp_path / "m"
    rc = cli.main(
        [
            "--mcap",
            str(log),
            "--scenario",
            "roundabout",
            "--out",
            str(out),
            "--no-progress",
            "--jobs",
            "2",
            "--no-plots",
        ]
    )
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    _check_table(res["table"], ["0.5"])
    assert res["params"]["mcap"]["truth_frames"] == 150
    assert res["table"]["cp6"]["0.5"]["fov"] > res["table"]["ego"]["0.5"]["fov"]
    # a log with no fusion server in it: the published-grid scoring says so, the re-fusion is scored
    assert "no fused grids" in res["published"]["missing"]


def test_a_log_with_nothing_to_score_is_refused_by_name(tmp_path):
    """A log without ground truth, scored in every mode: one line saying what is missing,
    exit 1, no traceback."""
    import subprocess

    from conftest import console
    from helpers import samples

    from cp_schemas import codec, keys
    from sim_bridge.mcap_io.writer import LogWriter

    log = tmp_path / "cpms-only.mcap"
    with LogWriter(log, visuals=False) as lw:
        for i in range(5):
            t = 1_000_000_000 * (i + 1)
            lw.record(keys.cpm("roundabout", 1), codec.encode(samples.cpm(1, seq=i + 1, t_ns=t)), t)
    for score in ("refused", "published", "both"):
        p = subprocess.run(
            [console("cp-eval"), "--mcap", str(log), "--score", score, "--out", str(tmp_path / score)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert p.returncode == 1, p.stdout + p.stderr
        assert "no ground truth frames" in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_quick_keeps_the_noise_and_duration_given():
    """--quick sets noise 0 and 2 m and 30 s only where the user gave none."""
    parse = cli.build_parser().parse_args
    quick = cli.eval_params(parse(["--quick"]))
    assert (quick.noises, quick.duration_s) == ((0.0, 2.0), 30.0)
    given = cli.eval_params(parse(["--quick", "--noise", "0", "--duration", "60"]))
    assert (given.noises, given.duration_s) == ((0.0,), 60.0)
    full = cli.eval_params(parse([]))
    assert (full.noises, full.duration_s) == ((0.0, 0.5, 1.0, 1.5, 2.0), 120.0)
