"""A recorded live run is recomputed bit for bit from its MCAP log by a fresh fusion core."""

from __future__ import annotations

import json
import subprocess
import time

from conftest import ROOT, console
from helpers.reproduce import reproduced_bit_for_bit

from cp_fusion_server.reproduce import reproduce
from cp_schemas import models
from sim_bridge.mcap_io import reader


def _record_live_run(
    procs, router: str, scenario: str, log, fusion_flags: list[str], link_flags: list[str], duration: float
) -> None:
    """cp-record + cp-fusion (seed 3, 200 cells, static map from truth) + three cp-agents + cp-sim."""
    common = ["--scenario", scenario, "--connect", router, "--mode", "client"]
    rec = procs.start(console("cp-record"), *common, "--out", str(log), name="record")
    fusion = procs.start(
        console("cp-fusion"),
        *common,
        "--static-map",
        "truth",
        "--grid-size",
        "200",
        "--seed",
        "3",
        *fusion_flags,
        name="fusion",
    )
    for sid in (1, 2, 3):
        procs.start(
            console("cp-agent"), *common, "--station-id", str(sid), "--source", "sim", *link_flags, name=f"agent{sid}"
        )
    sim = procs.start(
        console("cp-sim"),
        *common,
        "--sumocfg",
        str(ROOT / "scenarios/roundabout/roundabout.sumocfg"),
        "--pace",
        "realtime",
        "--duration",
        str(duration),
        "--connected",
        "ids:cv1,cv2,cv3",
        "--wait-agents",
        "3",
        "--loc-noise",
        "1.0",
        name="sim",
    )
    assert sim.wait(timeout=90) == 0, procs.output(sim)
    time.sleep(1.0)
    for p in (fusion, rec):
        p.terminate()
        p.wait(timeout=20)


def _reproduce_with(log, **changes):
    """Reproduce the log with ``changes`` applied to the ``fusion`` section its reports record."""
    msgs = []
    for k, m, _lt, _pt in reader.iter_models(log):
        if isinstance(m, models.ReliabilityReport) and m.config_json:
            cfg = json.loads(m.config_json)
            cfg["fusion"] |= changes
            m = m.model_copy(update={"config_json": json.dumps(cfg)})
        msgs.append((k, m))
    return reproduce(msgs)


def test_recorded_grids_are_recomputed_identically_from_the_log(router, procs, tmp_path):
    log = tmp_path / "run.mcap"
    _record_live_run(
        procs,
        router,
        "repro",
        log,
        ["--region.resolution", "0.5", "--fusion.tracking-mode", "predict", "--fusion.screening"],
        ["--delay-ms", "60", "--jitter-ms", "30", "--loss", "0.1"],
        duration=10,
    )
    out = subprocess.run([console("cp-log"), "reproduce", str(log)], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    n = int(out.stdout.split(": ")[1].split()[0])
    assert n > 50 and f"{n} identical" in out.stdout and "0 inputs missing" in out.stdout

    # the log opens in Foxglove/Lichtblick: every raw and visual schema is one their parser reads,
    # every message validates against it, and the layout's topics are all there
    from test_foxglove_schemas import log_schema_problems

    from sim_bridge.mcap_io.layout import cp_layout

    probs = log_schema_problems(log)
    assert {f"cp_schemas.{m.__name__}" for m in models.WIRE_MODELS} <= set(probs)
    assert {"foxglove.Grid", "foxglove.SceneUpdate", "foxglove.FrameTransform"} <= set(probs)
    assert all(p == [] for p in probs.values()), probs
    checked, errors, _res = reader.validate(log)
    assert checked > 1000 and errors == []
    topics = {lm.topic for lm in reader.iter_messages(log)}
    layout = json.loads(cp_layout("repro").to_json())
    panels = [i["content"] for i in layout["content"]["items"][0]["content"]["items"]]
    assert set().union(*(p["config"]["topics"] for p in panels)) <= topics

    # the comparison can fail: with another seed the particle filters differ, and so do grids
    msgs = [(k, m) for k, m, _lt, _pt in reader.iter_models(log)]
    enc = {m.grid.encoding.model_dump_json(exclude={"raw_bytes"}) for _k, m in msgs if isinstance(m, models.FusedGrid)}
    assert enc == {'{"quantization":"probability_u8","compression":"zstd"}'}  # the default, compact encoding
    changed = []
    for k, m in msgs:
        if isinstance(m, models.ReliabilityReport) and m.config_json:
            cfg = json.loads(m.config_json)
            cfg["fusion"]["seed"] = 4
            m = m.model_copy(update={"config_json": json.dumps(cfg)})
        changed.append((k, m))
    res = reproduce(changed)
    assert res.grids == n and res.identical < n and res.max_abs_diff > 0.1


def test_replayed_log_through_a_fresh_fusion_server_reproduces_the_recorded_grids(router, procs, tmp_path):
    """Live run -> log A; cp-replay A onto the bus -> a fresh cp-fusion --follow main, same flags
    -> log B: B's grids equal A's, step for step, whatever the replay's timing."""
    import numpy as np

    from cp_schemas import grids

    flags = ["--static-map", "truth", "--grid-size", "200", "--resolution", "0.5", "--seed", "5"]
    common = ["--scenario", "rep2", "--connect", router, "--mode", "client"]
    log_a, log_b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    procs.start(console("cp-record"), *common, "--out", str(log_a), name="record-a")
    procs.start(console("cp-fusion"), *common, *flags, name="fusion")
    for sid in (1, 2):
        procs.start(
            console("cp-agent"),
            *common,
            "--station-id",
            str(sid),
            "--source",
            "sim",
            "--jitter-ms",
            "40",
            "--delay-ms",
            "50",
            name=f"agent{sid}",
        )
    sim = procs.start(
        console("cp-sim"),
        *common,
        "--sumocfg",
        str(ROOT / "scenarios/roundabout/roundabout.sumocfg"),
        "--pace",
        "realtime",
        "--duration",
        "8",
        "--connected",
        "ids:cv1,cv2",
        "--wait-agents",
        "2",
        "--loc-noise",
        "1.0",
        name="sim",
    )
    assert sim.wait(timeout=90) == 0
    time.sleep(1.0)
    for p in procs.procs[1:]:
        if p.poll() is None:
            p.terminate()
            p.wait(timeout=20)
    # a second bus key space would need key rewriting: reuse rep2, with the live processes gone
    rec_b = procs.start(
        console("cp-record"), *common, "--out", str(log_b), "--keys", "cp/rep2/grid/again", name="record-b"
    )
    fresh = procs.start(console("cp-fusion"), *common, *flags, "--region", "again", "--follow", "main", name="fresh")
    time.sleep(2.0)
    replay = procs.start(
        console("cp-replay"),
        str(log_a),
        "--as-fast-as-possible",
        "--connect",
        router,
        "--mode",
        "client",
        name="replay",
    )
    assert replay.wait(timeout=120) == 0, procs.output(replay)
    time.sleep(3.0)
    for p in (fresh, rec_b):
        p.terminate()
        p.wait(timeout=20)
    a = {m.header.generation_time_ns: m for _k, m, _l, _p in reader.iter_models(log_a, ["cp/rep2/grid/main"])}
    b = {m.header.generation_time_ns: m for _k, m, _l, _p in reader.iter_models(log_b, ["cp/rep2/grid/again"])}
    assert len(a) > 40 and set(b) == set(a), (len(a), len(b))
    for t, ga in a.items():
        gb = b[t]
        assert [i.model_dump() for i in gb.header.inputs] == [i.model_dump() for i in ga.header.inputs]
        np.testing.assert_array_equal(grids.array_from_grid(gb.grid), grids.array_from_grid(ga.grid))


def test_live_server_with_centre_motion_and_calibrated_evidence_isreproduced_bit_for_bit(router, procs, tmp_path):
    """cp-eval --calibrate writes a table (its own run: seed 11); cp-fusion runs with the centre motion
    model and calibrated evidence from it; cp-log reproduce recomputes every recorded grid exactly."""
    table = tmp_path / "table.json"
    cal = subprocess.run(
        [
            console("cp-eval"),
            "--calibrate",
            str(table),
            "--seed",
            "11",
            "--duration",
            "6",
            "--noise",
            "0,1",
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert cal.returncode == 0 and table.exists(), cal.stderr
    stated = json.loads(table.read_text())
    assert stated["source"]["seed"] == 11 and stated["sigmas_m"] == [0.0, 1.0]
    assert "roundabout" in stated["source"]["map"]
    log = tmp_path / "run.mcap"
    _record_live_run(
        procs,
        router,
        "repcal",
        log,
        [
            "--fusion.particles.motion-model",
            "centre",
            "--fusion.evidence.kind",
            "calibrated",
            "--fusion.evidence.table",
            str(table),
        ],
        ["--delay-ms", "40", "--jitter-ms", "20"],
        duration=6,
    )
    reports = [m for _k, m, _l, _p in reader.iter_models(log, ["cp/repcal/reliability/main"])]
    cfg = json.loads([r for r in reports if r.config_json][-1].config_json)
    fusion = cfg["fusion"]
    assert fusion["particles"]["motion_model"] == "centre" and fusion["evidence"]["kind"] == "calibrated"
    assert fusion["evidence"]["table"]["sha256"] == stated["sha256"]
    n = reproduced_bit_for_bit(log, more_than=25)
    # the models matter: the same inputs under the paper's binary evidence give other grids
    res = _reproduce_with(log, evidence={"kind": "binary"})
    assert res.grids == n and res.identical < n
    # the live chain as published, and re-fused with the recorded configuration, are both scored
    ev = subprocess.run(
        [
            console("cp-eval"),
            "--mcap",
            str(log),
            "--scenario",
            "repcal",
            "--aoi-radius",
            "40",
            "--score",
            "both",
            "--no-plots",
            "--no-progress",
            "--warmup",
            "1",
            "--out",
            str(tmp_path / "ev"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert ev.returncode == 0, ev.stderr
    got = json.loads((tmp_path / "ev" / "results.json").read_text())
    pub, ref = got["published"]["table"]["cp6"], got["table"]["cp6"]
    (key,) = pub
    assert got["published"]["scored_frames"] > 20 and 0.0 < pub[key]["fov"] <= 1.0
    assert 0.0 <= pub[key]["occ_recall"] <= 1.0 and 0.0 <= pub[key]["occ_precision"] <= 1.0
    assert {"occ_recall_xown", "occ_precision_xown"} <= set(pub[key])  # NaN (null) when nothing else is in view
    assert got["params"]["mcap"]["server_config"]["fusion"]["evidence"]["kind"] == "calibrated"
    assert got["difference"]["cp6"][key]["fov"] == pub[key]["fov"] - ref[key]["fov"]
    assert "Published grids of the live chain" in (tmp_path / "ev" / "table.md").read_text()
    # a log missing its first truth grid (a recorder that joined a step late) scores the same:
    # tables and truth grids are matched by simulator step, not by their position in the log
    from cp_schemas import codec
    from sim_bridge.mcap_io.writer import LogWriter

    first = min(m.step for _k, m, _l, _p in reader.iter_models(log, ["cp/repcal/truthgrid"]))
    late = tmp_path / "late.mcap"
    with LogWriter(late, visuals=False) as lw:
        for k, m, lt, _pt in reader.iter_models(log):
            if not (isinstance(m, models.TruthGrid) and m.step == first):
                lw.record(k, codec.encode(m), lt)
    ev_late = subprocess.run(
        [*ev.args[:2], str(late), *ev.args[3:-1], str(tmp_path / "ev-late")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert ev_late.returncode == 0, ev_late.stderr
    got_late = json.loads((tmp_path / "ev-late" / "results.json").read_text())
    assert got_late["published"]["table"] == got["published"]["table"]


def test_live_server_with_box_consensus_and_more_particles_isreproduced_bit_for_bit(router, procs, tmp_path):
    """cp-fusion --object-consensus agents --particles 512 --fusion-stamp sim-step as a process:
    recorded in every report's config, every grid stamped at a simulator step (once) while the
    simulator runs, and cp-log
    reproduce recomputes every grid exactly; with the consensus off, other grids."""
    log = tmp_path / "run.mcap"
    _record_live_run(
        procs,
        router,
        "repcons",
        log,
        ["--fusion.object-consensus.move-agents", "--fusion.particles.count", "512", "--output.stamp", "sim-step"],
        ["--delay-ms", "40", "--jitter-ms", "20"],
        duration=8,
    )
    reports = [m for _k, m, _l, _p in reader.iter_models(log, ["cp/repcons/reliability/main"])]
    cfg = json.loads([r for r in reports if r.config_json][-1].config_json)
    fusion = cfg["fusion"]
    assert fusion["object_consensus"]["move_agents"] and fusion["particles"]["count"] == 512
    assert cfg["output"]["stamp"] == "sim-step" and "bus" not in cfg
    msgs = [m for _k, m, _l, _p in reader.iter_models(log)]
    steps = {m.time_ns for m in msgs if isinstance(m, models.Clock)}
    stamps = [m.header.generation_time_ns for m in msgs if isinstance(m, models.FusedGrid)]
    flowing = [t for t in stamps if t <= max(steps)]  # once the simulator stops, its clock goes stale
    assert len(flowing) > 35 and set(flowing) <= steps and len(set(flowing)) == len(flowing)
    n = reproduced_bit_for_bit(log, more_than=35)
    res = _reproduce_with(log, object_consensus=None)
    assert res.grids == n and res.identical < n
