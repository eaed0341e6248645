"""One configuration tree: cp-fusion's flags, files, presets and defaults come from the models."""

import json
import subprocess

import pytest
from conftest import console

from cp_fusion_server import presets, server
from cp_fusion_server.config import ServerConfig
from cp_fusion_server.core import FusionConfig, FusionParams
from cp_fusion_server.core.screening import ScreeningConfig
from cp_fusion_server.server_args import build_parser, config_from_args, old_flags_to_paths
from cp_schemas import cli
from cp_schemas.bus_config import BusConfig, bus_config_from_args
from cp_schemas.errors import ConfigurationError


def _cfg(*argv: str) -> ServerConfig:
    return config_from_args(build_parser().parse_args(old_flags_to_paths(list(argv))))


def test_a_bare_server_and_a_library_user_of_the_core_get_the_same_fusion():
    cfg = ServerConfig()
    mine, library = cfg.fusion_config(), FusionConfig(grid=cfg.grid_spec())
    assert mine == library
    for name in FusionConfig.model_fields:  # field for field, not only as a whole
        assert getattr(mine, name) == getattr(library, name), name
    # the shipped, evaluated configuration (docs/evaluation.md)
    assert (library.particles.count, library.particles.process_std_xy, library.particles.motion_model) == (
        1024,
        0.15,
        "centre",
    )
    assert library.evidence.kind == "soft" and library.latency_compensation
    assert library.object_consensus is not None and library.object_consensus.move_agents


def test_screening_is_switched_by_flag_and_trust_weighting_needs_it_off():
    """--fusion.screening / --no-fusion.screening (or screening = false); the paper's method does not
    screen whatever the default; trust weighting with screening on is refused, naming the way out."""
    assert _cfg("--fusion.screening").fusion.screening == ScreeningConfig()
    assert _cfg("--fusion.screening", "--no-fusion.screening").fusion.screening is None
    assert _cfg("--fusion.screening", "--set", "fusion.screening=false").fusion.screening is None
    assert presets.paper_fusion()["screening"] is False
    assert _cfg("--preset", "paper", "--fusion.screening").fusion.screening == ScreeningConfig()
    with pytest.raises(ConfigurationError, match="two trust designs.*--no-fusion.screening"):
        _cfg("--fusion.screening", "--fusion.trust-weighting")
    both = _cfg("--fusion.trust-weighting", "--no-fusion.screening").fusion
    assert both.trust_weighting and both.screening is None


def test_the_paper_preset_is_the_papers_method_and_cp_fusion_runs_it_by_name():
    spec = ServerConfig().grid_spec()
    paper = presets.paper_config(spec)
    assert (paper.particles.count, paper.particles.process_std_xy, paper.particles.motion_model) == (256, 0.3, "paper")
    assert paper.particles.yaw_proposal == "prior" and paper.evidence.kind == "binary"
    assert paper.object_consensus is None and paper.screening is None and not paper.latency_compensation
    assert (paper.sensor_model.p_m1_given_a1, paper.sensor_model.p_m1_given_a0) == (0.9, 0.1)
    assert _cfg("--preset", "paper").fusion_config() == paper
    # a flag applies over the preset; the preset only over the defaults
    over = _cfg("--preset", "paper", "--fusion.particles.count", "64").fusion_config()
    assert over == paper.model_copy(update={"particles": paper.particles.model_copy(update={"count": 64})})


def test_layers_apply_in_order_defaults_preset_file_flags_set(tmp_path):
    toml = tmp_path / "run.toml"
    toml.write_text(
        'scenario = "site"\n[region]\ngrid_size = 64\nresolution = 1.0\n'
        "[fusion.particles]\ncount = 300\n[fusion.screening]\nhold_max_s = 4.0\n"
    )
    cfg = _cfg("--preset", "paper", "--config", str(toml), "--region.grid-size", "80", "--set", "region.grid_size=96")
    assert cfg.scenario == "site" and cfg.region.resolution == 1.0 and cfg.region.grid_size == 96
    assert cfg.fusion.particles.count == 300 and cfg.fusion.particles.motion_model == "paper"  # file over preset
    assert cfg.fusion.screening is not None and cfg.fusion.screening.hold_max_s == 4.0
    assert _cfg("--config", str(toml), "--no-fusion.screening").fusion.screening is None
    js = tmp_path / "run.json"
    js.write_text(json.dumps({"fusion": {"evidence": {"kind": "binary"}, "object_consensus": False}}))
    cfg = _cfg("--config", str(js), "--scenario", "other")
    assert cfg.scenario == "other" and cfg.fusion.evidence.kind == "binary" and cfg.fusion.object_consensus is None


def test_print_config_shows_the_effective_tree_and_reads_back_as_a_config(tmp_path, capsys):
    assert server.main(["--print-config", "--tile", "-100,-100,0,100", "--fusion.particles.count", "512"]) == 0
    printed = capsys.readouterr().out
    tree = json.loads(printed)
    assert tree["region"]["tile"] == [-100.0, -100.0, 0.0, 100.0] and tree["fusion"]["particles"]["count"] == 512
    assert set(tree) == {"scenario", "bus", "region", "admission", "fusion", "output", "run"}
    f = tmp_path / "printed.json"
    f.write_text(printed)
    assert server.main(["--print-config", "--config", str(f)]) == 0
    assert capsys.readouterr().out == printed


def test_a_value_starting_with_a_dash_follows_its_flag():
    cfg = _cfg("--region.tile", "-100,-100,0,100", "--region.center", "-5.5,3")
    assert cfg.region.tile == (-100.0, -100.0, 0.0, 100.0) and cfg.region.center == (-5.5, 3.0)
    assert _cfg("--tile", "-100,-100,0,100").region.tile == (-100.0, -100.0, 0.0, 100.0)  # the old name too


def test_the_old_flags_name_the_same_settings():
    old = _cfg("--grid-size", "64", "--object-consensus", "boxes", "--particles", "512", "--evidence", "binary")
    new = _cfg(
        "--region.grid-size",
        "64",
        "--no-fusion.object-consensus.move-agents",
        "--fusion.particles.count",
        "512",
        "--fusion.evidence.kind",
        "binary",
    )
    assert old == new and new.fusion.object_consensus is not None and not new.fusion.object_consensus.move_agents
    assert _cfg("--object-consensus", "off").fusion.object_consensus is None


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--fusion.particles.count", "3"], "fusion.particles.count (--fusion.particles.count): Input should be"),
        (["--fusion.evidence.kind", "calibrated"], "fusion.evidence.table (--fusion.evidence.table): Field required"),
        (["--set", "fusion.nope=1"], "fusion.nope (--fusion.nope): Extra inputs are not permitted"),
        (["--set", "fusion.particles.count=many"], "fusion.particles.count"),
        (["--fusion.screening", "--fusion.trust-weighting"], "two trust designs"),
        (["--preset", "nosuch"], "--preset 'nosuch': one of paper"),
        (["--settings", "x.json"], "--settings is gone"),
    ],
)
def test_a_bad_setting_is_one_line_naming_its_path_and_exit_2(argv, message, capsys):
    assert server.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_a_zenoh_json5_given_to_config_is_refused_naming_the_new_flag(tmp_path, capsys):
    f = tmp_path / "zenoh.json5"
    f.write_text("{}")
    assert server.main(["--config", str(f)]) == 2
    assert "--bus.zenoh-config" in capsys.readouterr().err
    out = subprocess.run([console("cp-listen"), "--config", str(f)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--bus.zenoh-config" in out.stderr


def test_every_command_reads_the_bus_section_of_one_tree(tmp_path):
    f = tmp_path / "site.toml"
    f.write_text('[bus]\nmode = "client"\nconnect = ["tcp/127.0.0.1:7999"]\nlease_ms = 2500\n[fusion]\nseed = 3\n')
    p = cli.parser("cp-x", "a bus-only command")
    args = p.parse_args(["--config", str(f), "--set", "bus.lease_ms=3000", "--connect", "tcp/127.0.0.1:7000"])
    bus = bus_config_from_args(args)
    assert bus == BusConfig(mode="client", connect=["tcp/127.0.0.1:7000"], lease_ms=3000)  # flags over the file
    assert _cfg("--config", str(f)).bus == BusConfig(mode="client", connect=["tcp/127.0.0.1:7999"], lease_ms=2500)
    with pytest.raises(ConfigurationError, match="bus section only"):
        bus_config_from_args(p.parse_args(["--set", "fusion.seed=1"]))
    assert bus_config_from_args(p.parse_args(["--no-multicast", "--bus.zenoh-config", "z.json5"])) == BusConfig(
        multicast=False, zenoh_config="z.json5"
    )


def test_flags_and_help_come_from_the_models():
    text = build_parser().format_help()
    for name in FusionParams.model_fields:
        if name != "sensor_models":  # a dict: --config or --set only
            assert f"--fusion.{name.replace('_', '-')}" in text, name
    info = FusionParams.model_fields["particles"].annotation.model_fields["count"]
    assert info.description in text and "--fusion.particles.count N" in text
    entry = text.split("\n  --fusion.particles.count N", 1)[1].split("\n  --", 1)[0]
    assert info.description in entry and "(default: 1024)" in entry
