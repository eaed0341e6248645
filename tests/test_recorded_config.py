"""Recordings made before the configuration tree still reproduce.

The fixtures were made with cp-fusion as it was at commit ce8d42b (the flat settings):
``data/old_layout_run.mcap`` is a live run recorded by the old cp-fusion and cp-record
(``data/make_old_layout_log.sh``; the old code's own ``cp-log reproduce`` recomputed its 61 grids,
61 identical), and ``data/old_layout_configs.json`` holds, for several old command lines, the
settings an old report recorded and what the old core ran with (``data/make_old_layout_configs.py``).
"""

from __future__ import annotations

import json
import subprocess

import pytest
from conftest import ROOT, console

from cp_fusion_server.recorded_config import FLAT_DEFAULTS, PINNED, from_recorded, is_flat
from cp_fusion_server.reproduce import reproduce
from cp_schemas import codec, models
from cp_schemas.errors import ConfigurationError
from sim_bridge.mcap_io import reader
from sim_bridge.mcap_io.writer import LogWriter

DATA = ROOT / "tests" / "data"
OLD_LOG = DATA / "old_layout_run.mcap"
OLD = json.loads((DATA / "old_layout_configs.json").read_text())
OLD_GRIDS = 61  # what the old code's cp-log reproduce recomputed from OLD_LOG

# the old core's FusionConfig field -> today's path in FusionConfig (the rest keep their names)
CORE_NAMES = {
    "n_particles": "particles.count",
    "pf_proc_std_xy": "particles.process_std_xy",
    "pf_proc_std_yaw": "particles.process_std_yaw",
    "pf_max_gap_s": "particles.max_gap_s",
    "pf_yaw_proposal": "particles.yaw_proposal",
    "motion_model": "particles.motion_model",
    "wheelbase": "particles.wheelbase",
}
# the PFParams the old core handed its particle filters -> today's fusion.particles
FILTER_NAMES = {"n_particles": "count", "proc_std_xy": "process_std_xy", "proc_std_yaw": "process_std_yaw"}


def _at(tree: dict, path: str):
    for part in path.split("."):
        tree = tree[part]
    return tree


def _rewritten(src, dst, edit) -> None:
    """``src`` with every report's settings passed through ``edit`` (a dict -> dict), as ``dst``."""
    with LogWriter(dst, visuals=False) as lw:
        for k, m, lt, _pt in reader.iter_models(src):
            if isinstance(m, models.ReliabilityReport) and m.config_json:
                m = m.model_copy(update={"config_json": json.dumps(edit(json.loads(m.config_json)))})
            lw.record(k, codec.encode(m), lt)


@pytest.mark.parametrize("case", sorted(OLD))
def test_flat_settings_become_the_configuration_the_old_core_ran(case):
    """Field for field: the translated tree's core settings are the old run's FusionConfig and
    particle filter parameters, its grid is the old grid, and every server setting is kept."""
    old = OLD[case]
    flat = json.loads(old["recorded"])
    assert is_flat(flat)
    cfg = from_recorded(old["recorded"])
    fusion = json.loads(cfg.fusion_config().model_dump_json())
    for name, value in old["fusion_config"].items():
        # a stage today's core has more settings in is pinned to what the old one ran (PINNED)
        want = {**PINNED[name], **value} if name in PINNED and isinstance(value, dict) else value
        assert _at(fusion, CORE_NAMES.get(name, name)) == want, (case, name)
    for name, value in old["pf_params"].items():
        assert fusion["particles"][FILTER_NAMES.get(name, name)] == value, (case, name)
    # nothing in today's core is left to a default the old core did not have
    compared = {CORE_NAMES.get(n, n).split(".")[0] for n in old["fusion_config"]}
    assert set(fusion) == compared
    assert set(fusion["particles"]) == {FILTER_NAMES.get(n, n) for n in old["pf_params"]}
    s = {**FLAT_DEFAULTS, **flat}
    tree = json.loads(cfg.recorded_json())
    assert tree["scenario"] == s["scenario"] and tree["region"]["name"] == s["region"]
    assert tree["region"]["center"] == [s["center_x"], s["center_y"]]
    for name in ("grid_size", "resolution", "tile", "overlap_m", "zone_m", "static_map", "static_map_sha256"):
        assert tree["region"][name] == s[name], (case, name)
    for name in ("max_age_ms", "max_future_ms", "admit", "max_stations", "evict_after_s"):
        assert tree["admission"][name] == s[name], (case, name)
    assert tree["output"] == {
        "period_ms": s["period_ms"],
        "clock": s["clock"],
        "stamp": s["fusion_stamp"],
        "grid_encoding": s["grid_encoding"],
    }
    assert {k: tree["run"][k] for k in ("workers", "duration_s", "follow")} == {
        "workers": s["workers"],
        "duration_s": s["duration_s"],
        "follow": s["follow"],
    }


def test_fields_an_old_report_left_out_take_the_old_servers_defaults():
    """The case without particles, pf_process_std, ... is read as the old server read it: with its
    defaults (1024 particles, optimal headings, ...), not the recorded run's values."""
    old = OLD["omitted_fields"]
    assert set(old["omitted"]).isdisjoint(json.loads(old["recorded"]))
    fusion = from_recorded(old["recorded"]).fusion_config()
    assert fusion.particles.count == 1024 and fusion.particles.yaw_proposal == "optimal"
    assert fusion.particles.count != OLD["recorded_run"]["fusion_config"]["n_particles"]


def test_an_old_layout_log_is_reproduced_bit_for_bit_by_cp_log():
    """``cp-log reproduce`` on the old recording: every grid the old server published, identical."""
    reports = [m for _k, m, _l, _p in reader.iter_models(OLD_LOG) if isinstance(m, models.ReliabilityReport)]
    recorded = {r.config_json for r in reports if r.config_json}
    assert recorded == {OLD["recorded_run"]["recorded"]}  # the settings of the configs fixture's case
    out = subprocess.run([console("cp-log"), "reproduce", str(OLD_LOG)], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"{OLD_GRIDS} fused grids recomputed, {OLD_GRIDS} identical, max |dp| = 0, 0 inputs missing" in out.stdout


def test_the_translation_decides_the_grids():
    """The comparison can fail: the old report read with 1024 particles (its field dropped, so
    the old default) or another seed gives other grids."""
    msgs = [(k, m) for k, m, _lt, _pt in reader.iter_models(OLD_LOG)]
    for edit in ({"particles": None}, {"seed": 4}):

        def changed(m, edit=edit):
            cfg = {k: v for k, v in json.loads(m.config_json).items() if k not in edit}
            cfg |= {k: v for k, v in edit.items() if v is not None}
            return m.model_copy(update={"config_json": json.dumps(cfg)})

        res = reproduce(
            [(k, changed(m) if isinstance(m, models.ReliabilityReport) and m.config_json else m) for k, m in msgs]
        )
        assert res.grids == OLD_GRIDS and res.identical < OLD_GRIDS, edit


def test_an_unknown_old_field_is_refused_by_name(tmp_path):
    """A flat report with a field the old server never had: cp-log says which, exit 2."""
    bad = tmp_path / "bad.mcap"
    _rewritten(OLD_LOG, bad, lambda cfg: {**cfg, "pf_resample_every": 3})
    out = subprocess.run([console("cp-log"), "reproduce", str(bad)], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "unknown field 'pf_resample_every'" in out.stderr and "flat layout" in out.stderr
    with pytest.raises(ConfigurationError, match="object_consensus 'all'"):
        from_recorded(json.dumps({**json.loads(OLD["bare"]["recorded"]), "object_consensus": "all"}))
    # a bad value is named by the tree's path, said to come from the translated flat settings
    with pytest.raises(ConfigurationError, match=r"flat layout, translated.*region\.grid_size"):
        from_recorded(json.dumps({"grid_size": 3}))


def test_a_tree_layout_report_is_read_as_it_is():
    """Today's reports are not taken for flat ones: the tree's sections are objects."""
    from cp_fusion_server.config import ServerConfig

    cfg = ServerConfig.model_validate({"region": {"grid_size": 64}, "fusion": {"seed": 7}})
    doc = json.loads(cfg.recorded_json())
    assert not is_flat(doc) and is_flat({"region": "main"})
    assert from_recorded(cfg.recorded_json()) == cfg.model_copy(update={"bus": cfg.bus})


def test_cp_eval_reads_an_old_layout_log_with_the_translated_settings():
    """cp-eval --mcap's reading of the log's settings (logeval.recorded_server) on the old recording:
    the tree the old server ran, and the re-fusion's core settings from it."""
    from sim_bridge.evaluate.logeval import recorded_server
    from sim_bridge.evaluate.published import recorded_config

    tree, overrides = recorded_server(recorded_config(OLD_LOG, "oldlayout"))
    assert tree["region"]["center"] == [-80.0, 0.0] and tree["output"]["stamp"] == "now"
    old = OLD["recorded_run"]["fusion_config"]
    assert overrides["particles"]["count"] == old["n_particles"] == 256
    assert overrides["object_consensus"] == old["object_consensus"] and not overrides["object_consensus"]["move_agents"]
    assert overrides["evidence"] == old["evidence"] == {"kind": "binary"}


def test_a_screening_section_recorded_before_persistence_reproduces_without_it():
    """Screening's phantom / denial persistence (persist_m) came after recordings with screening on
    were made: a recorded screening section without it reads as persistence off, in either layout;
    one that records it keeps it."""
    from cp_fusion_server.config import ServerConfig

    old = from_recorded(OLD["screening_hold"]["recorded"]).fusion.screening
    assert old is not None and old.persist_m == 0.0 and old.hold_max_s == 2.5
    tree = json.loads(ServerConfig.model_validate({"fusion": {"screening": True}}).recorded_json())
    assert tree["fusion"]["screening"]["persist_m"] == 2.0
    assert from_recorded(json.dumps(tree)).fusion.screening.persist_m == 2.0
    del tree["fusion"]["screening"]["persist_m"]
    assert from_recorded(json.dumps(tree)).fusion.screening.persist_m == 0.0
