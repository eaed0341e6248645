"""The dockerised harness (deploy/harness), and quick checks of the deploy/ files.

The full harness is slow (a cached build plus six scenarios, minutes) and needs Docker:
    .venv/bin/python -m pytest -m harness tests/test_harness.py
The other tests here are fast and run in the normal suite (they skip without docker-compose).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"


def _compose() -> list[str] | None:
    if shutil.which("docker") and subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    return None


@pytest.mark.parametrize(
    "files",
    [
        ["compose.yaml"],
        ["compose.yaml", "compose.harness.yaml"],
        ["compose.yaml", "compose.harness.yaml", "compose.two-routers.yaml"],
        ["compose.yaml", "compose.harness.yaml", "compose.two-routers.yaml", "compose.sharded.yaml"],
        ["compose.yaml", "compose.publish.yaml", "compose.vehicle.yaml"],
        ["compose.yaml", "compose.harness.yaml", "compose.secure.yaml"],
    ],
)
def test_compose_files_resolve(files: list[str]) -> None:
    compose = _compose()
    if compose is None:
        pytest.skip("no docker compose / docker-compose")
    cmd = [*compose, "-p", "cph-config-check"]
    for f in files:
        cmd += ["-f", str(DEPLOY / f)]
    p = subprocess.run(
        cmd + ["config"],
        capture_output=True,
        text=True,
        cwd=DEPLOY,
        env={**os.environ, "CP_IMAGE": "cp-hybrid:check", "AGENT3_DELAY_MS": "80", "CP_CERTS": "/certs-check"},
    )
    assert p.returncode == 0, p.stderr
    out = p.stdout
    for svc in ["router", "sim", "fusion", "recorder", *[f"agent{i}" for i in range(1, 7)]]:
        assert f"  {svc}:" in out
    flat = " ".join(out.split())  # Compose v1 folds long commands
    if "compose.secure.yaml" in files:  # every command replaced: TLS, each its own certificate
        assert "--station-id 3 --source sim --mode client --connect tls/router:7447 --secure /certs/agent-3" in flat
        assert "python /opt/cp-tools/doors.py" in flat and "- /certs-check:/certs:ro" in flat
    else:
        assert "--station-id 3" in out and "--delay-ms 80" in out
    if "compose.two-routers.yaml" in files:
        assert "tcp/router-b:7447" in out
    if "compose.sharded.yaml" in files:
        assert "--tile=-100,-100,0,100" in out and "--tile=0,-100,100,100" in out and "--follow main" in out


def test_router_configs_load() -> None:
    zenoh = pytest.importorskip("zenoh")
    for f in sorted((DEPLOY / "routers").glob("*.json5")):
        zenoh.Config.from_file(str(f))


def test_harness_lists_scenarios() -> None:
    p = subprocess.run([sys.executable, str(DEPLOY / "harness.py"), "--list"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    names = [line.split()[0] for line in p.stdout.splitlines() if line.strip()]
    assert names[:1] == ["image-smoke"]
    assert {"e2e", "netem-delay", "agent-loss", "router-restart", "two-routers", "sharded"} <= set(names)


@pytest.mark.harness
@pytest.mark.timeout(1800)
def test_harness_all_scenarios(tmp_path: Path) -> None:
    if _compose() is None:
        pytest.skip("no docker compose / docker-compose")
    out = tmp_path / "harness.json"
    p = subprocess.run([str(DEPLOY / "harness"), "--json", str(out)], text=True, timeout=1750)
    res = json.loads(out.read_text())
    failed = [r for r in res["results"] if r["status"] == "FAIL"]
    assert p.returncode == 0 and not failed, failed


def test_failure_dumps_keep_a_routers_events_and_drop_its_repeated_status_lines() -> None:
    sys.path.insert(0, str(DEPLOY))
    from harnesslib.stack import quiet_status

    log = ["r | 10:00 cp-router INFO join router/a"] + [
        f"r | 10:{i:02} cp-router INFO status: 0 routers" for i in range(40)
    ]
    log += ["r | 10:41 cp-router WARNING not linked to tcp/router-a:7447"]
    out = quiet_status("\n".join(log), 15).splitlines()
    assert out == ["(39 older status lines left out)", log[0], log[-2], log[-1]]


def test_the_secure_scenario_reads_the_intruders_lines_as_doors_py_prints_them() -> None:
    sys.path.insert(0, str(DEPLOY))
    from harnesslib.secure import _doors_module, doors_seen

    doors = _doors_module()
    gossip, grid = doors.Door("gossip"), doors.Door("grid")
    gossip.add(tries=3, peers=0)
    grid.add(tries=6, **{"agent-6": 3})
    grid.note = "put forged grids | and more"
    log = "\n".join(f"doors-1 | doors t={i}s {d.line()}" for i in (3, 6) for d in (gossip, grid))
    gossip.add(tries=1, through=2)
    seen = doors_seen(log + f"\ndoors-1 | doors t=9s {gossip.line()}")
    assert seen["gossip"] == ({"tries": 4, "through": 2, "peers": 0}, "not tried yet")
    assert seen["grid"] == ({"tries": 6, "through": 0, "agent-6": 3}, "put forged grids | and more")
