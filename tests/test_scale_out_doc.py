"""docs/scale-out.md's region-sharding block runs as written on loopback: the two tiles cover
the shipped roundabout, so each shard fuses agents, and cp-log stitch writes grids of the whole
map from the two tiles of the same step."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

from conftest import ROOT, free_port

from cp_schemas import models
from cp_schemas.geometry import tiles
from sim_bridge.mcap_io import reader


def _sharding_block() -> str:
    text = (ROOT / "docs/scale-out.md").read_text()
    section = text[text.index("## Region sharding") :]
    m = re.search(r"```bash\n(.*?)```", section, re.S)
    assert m is not None, "no bash block in the region-sharding section"
    return m.group(1)


def test_the_documented_tiles_cover_the_shipped_map():
    block = _sharding_block()
    tile_list = [tiles.parse_tile(t) for t in re.findall(r"--region\.tile (\S+)", block)]
    assert len(tile_list) == 2
    assert (min(t[0] for t in tile_list), min(t[1] for t in tile_list)) == (-100.0, -100.0)
    assert (max(t[2] for t in tile_list), max(t[3] for t in tile_list)) == (100.0, 100.0)
    assert sum((t[2] - t[0]) * (t[3] - t[1]) for t in tile_list) == 200.0 * 200.0  # no gap, no overlap


def test_the_region_sharding_block_runs_as_written(tmp_path: Path):
    port = free_port()
    block = _sharding_block().replace("ROUTER:7447", f"127.0.0.1:{port}")
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}", PYTHONUNBUFFERED="1")
    log_path = tmp_path / "block.log"
    with open(log_path, "w+b") as log:
        shell = subprocess.Popen(
            ["bash", "-c", block], cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
    try:
        shell.wait(timeout=600)
    finally:
        if shell.poll() is None:
            os.killpg(shell.pid, signal.SIGKILL)  # the block's own process group: what it started
            shell.wait()
    out = log_path.read_text(errors="replace")
    heard: dict[str, set[int]] = {}
    for _k, m, _l, _p in reader.iter_models(tmp_path / "run.mcap", ["cp/roundabout/grid/*"]):
        if isinstance(m, models.FusedGrid):
            heard.setdefault(m.header.region, set()).update(m.header.agents)
    assert set(heard) == {"west", "east"}, out[-3000:]
    assert heard["west"] and heard["east"], (heard, out[-3000:])  # each tile holds agents of the map
    m = re.search(r"stitched\.mcap: (\d+) stitched grids, one per step with every tile \(roundabout: east\+west\)", out)
    assert m is not None and int(m.group(1)) > 0, out[-3000:]
    stitched = [
        g for _k, g, _l, _p in reader.iter_models(tmp_path / "stitched.mcap") if isinstance(g, models.FusedGrid)
    ]
    assert len(stitched) == int(m.group(1))
    assert len({g.header.generation_time_ns for g in stitched}) == len(stitched)  # one grid per step
