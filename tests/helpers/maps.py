"""The generated test maps (sim_bridge.world.mapgen), built once per test process into a
temporary folder removed at exit, shared by every test module that asks."""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

_CACHE = Path(tempfile.mkdtemp(prefix="cp-test-maps-"))
atexit.register(shutil.rmtree, _CACHE, True)


@functools.cache
def map_cfg(name: str) -> Path:
    """The .sumocfg of generated map ``name`` (grid, spider, random, crossing, city)."""
    from sim_bridge.world.mapgen import ensure_map

    return ensure_map(name, _CACHE)
