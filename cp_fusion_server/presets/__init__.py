"""Named presets of the configuration tree, kept as data (``NAME.toml`` beside this file).

A preset is a partial tree applied over the defaults and under ``--config`` and the flags
(``cp-fusion --preset paper``). ``paper`` is the paper's method; the evaluator's baseline
rows run the same preset (``paper_config``).
"""

from __future__ import annotations

import copy
import functools
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from cp_schemas import config_tree
from cp_schemas.errors import ConfigurationError
from cp_schemas.geometry.grid import GridSpec

from ..core.pipeline import FusionConfig

__all__ = ["names", "load", "paper_config", "paper_fusion"]


def names() -> list[str]:
    return sorted(
        f.name.removesuffix(".toml") for f in resources.files(__package__).iterdir() if f.name.endswith(".toml")
    )


@functools.cache
def _packaged(name: str) -> dict[str, Any]:
    return tomllib.loads(resources.files(__package__).joinpath(f"{name}.toml").read_text())


def load(spec: str) -> dict[str, Any]:
    """The partial tree of a preset: a shipped name (``paper``) or a TOML/JSON file."""
    if spec in names():
        return _packaged(spec)
    if spec.endswith((".toml", ".json")):
        return config_tree.load_file(Path(spec))
    raise ConfigurationError(f"--preset {spec!r}: one of {', '.join(names())}, or a .toml/.json file")


def paper_fusion() -> dict[str, Any]:
    """The ``fusion`` section of the paper preset (a fresh copy)."""
    return copy.deepcopy(_packaged("paper").get("fusion", {}))


def paper_config(grid: GridSpec, **over: Any) -> FusionConfig:
    """The paper's method on ``grid``; ``over``: fields on top (a dict merges into its section)."""
    return FusionConfig.model_validate(config_tree.merge(paper_fusion(), {"grid": grid, **over}))
