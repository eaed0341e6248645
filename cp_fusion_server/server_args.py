"""cp-fusion's command line, derived from the configuration tree (``config.ServerConfig``).

Every setting's flag is its path in the tree (``--fusion.particles.count``), its help the
field's description, its default the model's; ``--preset NAME``, ``--config FILE`` (TOML or
JSON) and ``--set PATH=VALUE`` give settings by the same paths. The tree is built once here,
every file it names read once.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from cp_schemas import cli, config_tree, signing
from cp_schemas.errors import ConfigurationError

from . import presets
from .config import SECTIONS, ServerConfig


def add_tree_arguments(
    p: argparse.ArgumentParser, sections: tuple[str, ...] = SECTIONS, print_config: bool = True
) -> None:
    """``--preset``, ``--config``, ``--set``, ``--print-config`` and the sections' flags (cp-eval
    and cp-demo take cp-fusion's sections by the same flags)."""
    p.add_argument(
        "--preset",
        default=None,
        metavar="NAME|FILE",
        help=f"a named partial tree under --config and the flags: {', '.join(presets.names())} (paper: the "
        "paper's method, cp-eval's baseline), or a .toml/.json file",
    )
    config_tree.add_file_arguments(p)
    if print_config:
        p.add_argument(
            "--print-config", action="store_true", help="print the effective configuration tree as JSON and exit"
        )
    flags = config_tree.TreeFlags(ServerConfig, sections)
    flags.add_to(p)
    p.set_defaults(tree_flags=flags)


def build_parser() -> argparse.ArgumentParser:
    p = cli.parser(
        "cp-fusion",
        "Fuse the agents' CPMs into a probabilistic occupancy grid (paper §III) and publish the grid, the "
        "uncertainty map and the reliability report. Every setting is a path in one configuration tree "
        "(sections bus, region, admission, fusion, output, run): a flag --SECTION.KEY, a line of --config FILE "
        "or --set SECTION.KEY=VALUE; --print-config shows the tree.",
        bus_mode=None,
    )
    add_tree_arguments(p)
    signing.add_signing_key_argument(p, "every grid, uncertainty map and report")
    p.set_defaults(scenario=None)  # unset: the --config file's, or the default
    return p


def tree_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The merged partial tree of the preset, the --config file, the flags and --set (in that order)."""
    layers = [presets.load(args.preset) if args.preset else {}]
    layers.append(config_tree.load_file(Path(args.config)) if args.config is not None else {})
    layers.append(args.tree_flags.overrides(args))
    layers.append(config_tree.parse_sets(args.settings))
    if args.scenario is not None:
        layers.append({"scenario": args.scenario})
    return config_tree.merge(*layers)


def config_from_args(args: argparse.Namespace) -> ServerConfig:
    """The effective ``ServerConfig`` of the command line (the static map file hashed here)."""
    tree = tree_from_args(args)
    region = tree.get("region", {})
    static = region.get("static_map", "none") if isinstance(region, dict) else "none"
    if static not in ("none", "truth") and "static_map_sha256" not in region:
        from .static_maps import file_sha256

        try:
            tree = config_tree.merge(tree, {"region": {"static_map_sha256": file_sha256(static)}})
        except OSError as err:
            raise ConfigurationError(f"region.static_map {static}: {err.strerror}") from None
    cfg = config_tree.build(ServerConfig, tree)
    check_trust_design(cfg)
    return cfg


def check_trust_design(cfg: ServerConfig) -> None:
    """Screening and trust weighting exclude each other."""
    if cfg.fusion.screening is not None and cfg.fusion.trust_weighting:
        raise ConfigurationError(
            "fusion.trust_weighting (--fusion.trust-weighting) and fusion.screening (--fusion.screening) are two "
            "trust designs: choose one (trust weighting needs --no-fusion.screening, or fusion.screening = false)"
        )


# The flags of the flat command line before the tree, kept so existing scripts run: each is
# rewritten to its path before parsing (same value). New scripts use the paths; --help lists
# only those.
_OLD_FLAGS = {
    "--region": "--region.name",
    "--center": "--region.center",
    "--grid-size": "--region.grid-size",
    "--resolution": "--region.resolution",
    "--tile": "--region.tile",
    "--overlap-m": "--region.overlap-m",
    "--zone-m": "--region.zone-m",
    "--static-map": "--region.static-map",
    "--max-age-ms": "--admission.max-age-ms",
    "--max-future-ms": "--admission.max-future-ms",
    "--admit": "--admission.admit",
    "--max-stations": "--admission.max-stations",
    "--evict-after-s": "--admission.evict-after-s",
    "--period-ms": "--output.period-ms",
    "--clock": "--output.clock",
    "--fusion-stamp": "--output.stamp",
    "--grid-encoding": "--output.grid-encoding",
    "--tracking": "--fusion.tracking-mode",
    "--latency-compensation": "--fusion.latency-compensation",
    "--no-latency-compensation": "--no-fusion.latency-compensation",
    "--trust-weighting": "--fusion.trust-weighting",
    "--screening": "--fusion.screening",
    "--screening-hold-max-s": "--fusion.screening.hold-max-s",
    "--dilation-m": "--fusion.dilation-margin",
    "--uncertainty-band": "--fusion.uncertainty-band",
    "--cov-threshold-m": "--fusion.cov-threshold",
    "--p-hit": "--fusion.sensor-model.p-m1-given-a1",
    "--p-false-alarm": "--fusion.sensor-model.p-m1-given-a0",
    "--motion-model": "--fusion.particles.motion-model",
    "--particles": "--fusion.particles.count",
    "--pf-process-std": "--fusion.particles.process-std-xy",
    "--pf-yaw-proposal": "--fusion.particles.yaw-proposal",
    "--evidence": "--fusion.evidence.kind",
    "--evidence-table": "--fusion.evidence.table",
    "--soft-sigma-scale": "--fusion.evidence.sigma-scale",
    "--calibrated-free": "--fusion.evidence.free",
    "--registration": "--fusion.registration",
    "--cooperative-localization": "--fusion.cooperative-localization",
    "--seed": "--fusion.seed",
    "--workers": "--run.workers",
    "--duration": "--run.duration-s",
    "--follow": "--run.follow",
    "--status-every": "--run.status-every-s",
}
_OLD_CHOICES = {  # old flags whose value became a switch
    ("--object-consensus", "off"): ["--no-fusion.object-consensus"],
    ("--object-consensus", "boxes"): ["--fusion.object-consensus", "--no-fusion.object-consensus.move-agents"],
    ("--object-consensus", "agents"): ["--fusion.object-consensus", "--fusion.object-consensus.move-agents"],
    ("--occupied-prior", "on"): ["--fusion.evidence.occupied-prior"],
    ("--occupied-prior", "off"): ["--no-fusion.evidence.occupied-prior"],
}


def old_flags_to_paths(argv: list[str]) -> list[str]:
    """``--grid-size 200`` -> ``--region.grid-size 200`` (see ``_OLD_FLAGS``)."""
    out: list[str] = []
    items = iter(argv)
    for token in items:
        flag, eq, value = token.partition("=")
        if flag in ("--object-consensus", "--occupied-prior"):
            value = value if eq else next(items, "")
            if (flag, value) not in _OLD_CHOICES:
                raise ConfigurationError(f"{flag} {value!r}: see --help for its path in the tree")
            out += _OLD_CHOICES[(flag, value)]
        elif flag == "--settings":
            raise ConfigurationError("--settings is gone: --config FILE takes the tree (cp-fusion --print-config)")
        else:
            out.append(_OLD_FLAGS[flag] + eq + value if flag in _OLD_FLAGS else token)
    return out
