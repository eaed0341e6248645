"""The harness's shared pieces: paths, run ids, process helpers, cleanup, results."""

from __future__ import annotations

import os
import shutil
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol


class StackLike(Protocol):
    """What cleanup needs of a stack (harnesslib.stack.Stack)."""

    def down(self) -> None: ...


class HarnessLike(Protocol):
    """What a stack needs of the harness (harnesslib.build.Harness), so stack need not import it."""

    image: str
    compose: list[str]
    keep: bool
    work: Path


DEPLOY = Path(__file__).resolve().parent.parent


ROOT = DEPLOY.parent


CACHE = DEPLOY / ".cache"


LABEL = "cp-hybrid.harness"


RUN_ID = f"{time.strftime('%m%d%H%M%S')}{os.getpid() % 10000:04d}"


RUN_LABEL = f"{LABEL}.run={RUN_ID}"


SCENARIO = os.environ.get("CP_SCENARIO", "roundabout")


AGENTS = [1, 2, 3, 4, 5, 6]


ENTRY_POINTS = ["cp-router", "cp-sim", "cp-agent", "cp-fusion", "cp-record"]


T0 = time.monotonic()


class Fail(Exception):
    """The scenario ran and something was wrong."""


class Pending(Exception):
    """The scenario cannot run yet (a process or field it needs does not exist yet)."""


def log(msg: str) -> None:
    print(f"[harness {time.monotonic() - T0:7.1f}s] {msg}", file=sys.stderr, flush=True)


def run(
    cmd: list[str],
    *,
    check: bool = True,
    timeout: float | None = 600,
    env: dict | None = None,
    quiet: bool = False,
    cwd: Path | None = None,
) -> subprocess.CompletedProcess:
    if not quiet:
        log("$ " + " ".join(cmd))
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=cwd, env={**os.environ, **(env or {})})
    if check and p.returncode != 0:
        raise Fail(f"command failed ({p.returncode}): {' '.join(cmd)}\n{p.stdout[-2000:]}{p.stderr[-3000:]}")
    return p


def wait_for(what: str, cond: Callable[[], object], timeout: float, every: float = 0.25):
    """Poll cond() until it returns something truthy; Fail after timeout. Returns (value, seconds)."""
    t = time.monotonic()
    while True:
        v = cond()
        if v:
            return v, time.monotonic() - t
        if time.monotonic() - t > timeout:
            raise Fail(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(every)


def compose_base() -> list[str]:
    if run(["docker", "compose", "version"], check=False, quiet=True).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    raise SystemExit("harness: neither `docker compose` nor `docker-compose` works")


class Cleanup:
    """Everything this run created, removed again at exit, on failure and on signals."""

    def __init__(self) -> None:
        self.stacks: list[StackLike] = []
        self.done = False

    def sweep(self) -> None:
        for s in list(self.stacks):
            s.down()
        # Anything left with this run's label or one of its project names (docker run, networks).
        filters = [f"label={RUN_LABEL}"] + [f"label=com.docker.compose.project={s.project}" for s in self.stacks]
        for flt in filters:
            ids = run(["docker", "ps", "-aq", "--filter", flt], check=False, quiet=True).stdout.split()
            if ids:
                run(["docker", "rm", "-f", "-v", *ids], check=False, quiet=True)
            nets = run(["docker", "network", "ls", "-q", "--filter", flt], check=False, quiet=True).stdout.split()
            if nets:
                run(["docker", "network", "rm", *nets], check=False, quiet=True)
            vols = run(["docker", "volume", "ls", "-q", "--filter", flt], check=False, quiet=True).stdout.split()
            if vols:
                run(["docker", "volume", "rm", "-f", *vols], check=False, quiet=True)
        self.stacks.clear()

    def leftovers(self) -> list[str]:
        out = []
        for kind in (["ps", "-a"], ["network", "ls"], ["volume", "ls"]):
            r = run(["docker", *kind, "-q", "--filter", f"label={LABEL}"], check=False, quiet=True)
            out += [f"{kind[0]}:{i}" for i in r.stdout.split()]
        return out


CLEANUP = Cleanup()


def read_mcap(path: Path, after_ns: int | None = None) -> dict[str, dict]:
    """Topic -> {count, first_ns, last_ns, schema, after} of a recorder file (after: messages
    logged after after_ns); Fail if unreadable."""
    from mcap.reader import make_reader

    topics: dict[str, dict] = {}
    try:
        with open(path, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                t = topics.setdefault(
                    channel.topic,
                    {
                        "count": 0,
                        "first_ns": message.log_time,
                        "last_ns": message.log_time,
                        "schema": schema.name if schema else "",
                        "after": 0,
                    },
                )
                t["count"] += 1
                if after_ns is not None and message.log_time > after_ns:
                    t["after"] += 1
                t["last_ns"] = max(t["last_ns"], message.log_time)
    except Exception as e:
        raise Fail(f"{path.name} is not a readable MCAP file: {type(e).__name__}: {e}") from e
    return topics


def median(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


@dataclass
class Result:
    name: str
    status: str  # PASS FAIL PENDING SKIP
    seconds: float
    detail: str = ""


@dataclass
class Scenario:
    name: str
    fn: Callable[[Any], str]  # called with the Harness
    needs: list[str]
    about: str
