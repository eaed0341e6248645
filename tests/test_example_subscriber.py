"""examples/real_vehicle_subscriber.py as a user runs it: a usage error without arguments, and
'position not known yet' said once, not at the grid rate (a real router, the example as a process)."""

from __future__ import annotations

import subprocess
import sys
import time

from conftest import ROOT
from helpers import samples

from cp_schemas import keys

EXAMPLE = str(ROOT / "examples" / "real_vehicle_subscriber.py")


def test_no_arguments_is_a_usage_error():
    r = subprocess.run([sys.executable, EXAMPLE], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2
    assert r.stderr.startswith("usage: real_vehicle_subscriber") and "give --station-id N" in r.stderr
    assert "Traceback" not in r.stderr


def test_unknown_position_is_said_once_then_the_grid_prints(bus, router, procs):
    p = procs.start(
        sys.executable,
        *(EXAMPLE, "--station-id", "7", "--count", "1", "--no-map", "--mode", "client", "--connect", router),
        name="example",
    )

    def publish_until(want: str, *, cpm: bool) -> None:
        deadline = time.monotonic() + 30
        while want not in procs.output(p):
            assert p.poll() is None, procs.output(p)
            assert time.monotonic() < deadline, procs.output(p)[-3000:]
            if cpm:
                bus.publish(keys.cpm("roundabout", 7), samples.cpm())
            for _ in range(10):  # a burst of grids at a grid rate and more
                bus.publish(keys.grid("roundabout"), samples.fused_grid())
            time.sleep(0.2)

    publish_until("vehicle position not known yet", cpm=False)
    for _ in range(5):  # more grids without a position: heard, not said again
        bus.publish(keys.grid("roundabout"), samples.fused_grid())
        time.sleep(0.2)
    publish_until("grid seq=3", cpm=True)
    assert p.wait(timeout=30) == 0
    out = procs.output(p)
    assert out.count("vehicle position not known yet") == 1
    assert out.count("vehicle position known from station 7's CPMs") == 1
