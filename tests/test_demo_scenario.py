"""cp-demo --scenario: every process the demo starts speaks on cp/<scenario>/..., a short real run."""

from __future__ import annotations

import json
import subprocess

from conftest import console
from mcap.reader import make_reader

from sim_bridge.mcap_io import attribution


def test_demo_runs_every_process_in_the_scenario_key_space(tmp_path):
    r = subprocess.run(
        [
            console("cp-demo"),
            *("--scenario", "eco01", "--agents", "2", "--duration", "4", "--grid-size", "120"),
            *("--out", str(tmp_path)),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["scenario"] == "eco01"
    assert s["agents_seen"] == 2 and s["grids"] > 0  # the demo heard them on cp/eco01/...
    with open(tmp_path / "run.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    # every bus key the recorder wrote (its own attribution channel, cp/_attribution, is no bus key)
    raw = {c.topic for c in summary.channels.values() if c.topic.startswith("cp/") and c.topic != attribution.TOPIC}
    assert {"cp/eco01/truth", "cp/eco01/clock", "cp/eco01/map", "cp/eco01/grid/main"} <= raw
    assert {"cp/eco01/cpm/1", "cp/eco01/cpm/2"} <= raw
    assert all(t.startswith("cp/eco01/") for t in raw), sorted(raw)
