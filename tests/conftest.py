"""Shared fixtures: real Zenoh routers on loopback, real processes, free ports."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def console(name: str) -> str:
    """Path of one of our console scripts in the test's virtualenv."""
    path = BIN / name
    if not path.exists():
        raise FileNotFoundError(f"{path} missing: run ./cp-hybrid setup")
    return str(path)


def wait_port(port: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port} after {timeout} s")


class Procs:
    """Processes started by a test; all are killed at teardown."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []

    def start(self, *cmd: str, name: str = "proc", env: dict | None = None) -> subprocess.Popen:
        log_path = self.tmp / f"{name}-{len(self.procs)}.log"
        e = dict(os.environ, PYTHONUNBUFFERED="1")
        if env:
            e.update(env)
        with open(log_path, "w+b") as log:  # the child keeps its own descriptor
            p = subprocess.Popen(list(cmd), stdout=log, stderr=subprocess.STDOUT, env=e, cwd=ROOT)
        p.log_path = log_path  # type: ignore[attr-defined]
        self.procs.append(p)
        return p

    @staticmethod
    def output(p: subprocess.Popen) -> str:
        return Path(p.log_path).read_text(errors="replace")  # type: ignore[attr-defined]

    def wait_output(self, p: subprocess.Popen, want: str | Callable[[str], bool], timeout: float = 15.0) -> str:
        """Until the process's output holds ``want`` (a text, or a test of the whole output);
        fails if the process ends first or the time runs out. Returns the output."""
        holds = want if callable(want) else lambda out: want in out
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            out = self.output(p)
            if holds(out):
                return out
            assert p.poll() is None, f"the process ended before its output held {want!r}:\n{out[-3000:]}"
            time.sleep(0.05)
        raise AssertionError(f"{want!r} not in the output after {timeout} s:\n{self.output(p)[-3000:]}")

    def stop_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture
def procs(tmp_path: Path):
    ps = Procs(tmp_path)
    yield ps
    ps.stop_all()


@pytest.fixture
def router(procs: Procs) -> str:
    """A real cp-router on a free loopback port; yields its endpoint."""
    port = free_port()
    procs.start(console("cp-router"), "--listen", f"tcp/127.0.0.1:{port}", name="router")
    wait_port(port)
    return f"tcp/127.0.0.1:{port}"


@pytest.fixture
def bus(router: str):
    """A client Bus in the test process, connected to the router."""
    from cp_schemas.bus import Bus, BusConfig

    b = Bus(BusConfig(mode="client", connect=[router]))
    yield b
    b.close()


def _skip_reason(report: pytest.TestReport) -> str:
    longrepr = report.longrepr
    reason = longrepr[2] if isinstance(longrepr, tuple) else str(longrepr)
    return reason.removeprefix("Skipped: ")


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    """One line per group of skipped tests, with its reason and how to run them: a reason
    ``GROUP: what is missing; the fix`` (e.g. helpers/etsi_asn1.py's) is printed as
    ``39 GROUP tests skipped: what is missing; the fix``; other reasons as they are."""
    groups: dict[str, int] = {}
    for report in terminalreporter.stats.get("skipped", []):
        reason = _skip_reason(report)
        groups[reason] = groups.get(reason, 0) + 1
    for reason, n in sorted(groups.items(), key=lambda kv: -kv[1]):
        group, sep, rest = reason.partition(": ")
        named = bool(sep) and group.isalnum() and group.isupper()
        tests = "test" if n == 1 else "tests"
        line = f"{n} {group} {tests} skipped: {rest}" if named else f"{n} {tests} skipped: {reason}"
        terminalreporter.write_line(line, yellow=True)
