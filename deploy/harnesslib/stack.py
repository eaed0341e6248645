"""A compose project under test (Stack), and a bus probe from this host into it (Probe)."""

from __future__ import annotations

import json
import re
import subprocess
import time
from collections.abc import Iterable
from pathlib import Path

from .base import AGENTS, CLEANUP, DEPLOY, RUN_ID, SCENARIO, Fail, HarnessLike, Pending, log, read_mcap, run


class Stack:
    """One compose project: compose.yaml (+ overrides) under a unique project name."""

    def __init__(self, h: HarnessLike, name: str, extra_files: Iterable[str] = (), env: dict | None = None) -> None:
        self.h = h
        self.project = re.sub(r"[^a-z0-9_-]", "", f"cph{RUN_ID}-{name}".lower())
        self.files = ["compose.yaml", "compose.harness.yaml", *extra_files]
        self.env = {"CP_IMAGE": h.image, "CP_SCENARIO": SCENARIO, "COMPOSE_PROJECT_NAME": self.project, **(env or {})}
        self.up_done = False
        CLEANUP.stacks.append(self)

    def compose(self, *args: str, check: bool = True, timeout: float = 300) -> subprocess.CompletedProcess:
        cmd = [*self.h.compose, "-p", self.project]
        for f in self.files:
            cmd += ["-f", str(DEPLOY / f)]
        return run(cmd + list(args), check=check, timeout=timeout, env=self.env, cwd=DEPLOY)

    def up(self, *services: str) -> None:
        self.up_done = True
        self.compose("up", "-d", "--no-build", *services)

    def cid(self, service: str) -> str:
        ids = self.compose("ps", "-q", service, check=False).stdout.split()
        if not ids:
            raise Fail(f"no container for service {service}")
        return ids[0]

    def cids(self) -> dict[str, str]:
        """Every container of the project by service, in one call (cid() asks compose each time)."""
        fmt = '{{.ID}} {{.Label "com.docker.compose.service"}}'
        flt = f"label=com.docker.compose.project={self.project}"
        rows = run(["docker", "ps", "-a", "--no-trunc", "--filter", flt, "--format", fmt], quiet=True).stdout
        return {svc: cid for cid, svc in (ln.split() for ln in rows.splitlines() if len(ln.split()) == 2)}

    def net(self, short: str) -> str:
        return f"{self.project}_{short}"

    def ip(self, service: str, net: str) -> str:
        r = run(["docker", "inspect", "-f", "{{json .NetworkSettings.Networks}}", self.cid(service)], quiet=True)
        nets = json.loads(r.stdout)
        ip = (nets.get(self.net(net)) or {}).get("IPAddress")
        if not ip:
            raise Fail(f"{service} has no address on {self.net(net)} ({list(nets)})")
        return ip

    def running(self, service: str) -> bool:
        r = run(["docker", "inspect", "-f", "{{.State.Running}}", self.cid(service)], check=False, quiet=True)
        return r.stdout.strip() == "true"

    def exec(self, service: str, *cmd: str, check: bool = True) -> subprocess.CompletedProcess:
        return run(["docker", "exec", "-u", "0", self.cid(service), *cmd], check=check)

    def logs(self, service: str, tail: int = 40) -> str:
        r = self.compose("logs", "--no-color", "--tail", str(tail), service, check=False)
        return r.stdout + r.stderr

    def copy_out(self, service: str, path: str, dest: Path) -> Path:
        run(["docker", "cp", f"{self.cid(service)}:{path}", str(dest)])
        return dest

    def down(self) -> None:
        if self in CLEANUP.stacks:
            CLEANUP.stacks.remove(self)
        if self.h.keep:
            log(f"--keep: leaving project {self.project} up")
            return
        self.compose("down", "-v", "--remove-orphans", "-t", "5", check=False, timeout=180)

    def dump_logs(self, services: Iterable[str], lines: int = 15) -> str:
        """The last lines of each service's log for a failure message. A router's periodic
        status lines are left out but the newest, so they do not push out its join, gone and
        warning lines."""
        return "\n".join(f"--- {s} ---\n{quiet_status(self.logs(s, 300), lines)}" for s in services)


def quiet_status(log_text: str, lines: int) -> str:
    """The last `lines` lines of a log with every " status: " line dropped but the newest."""
    rows = log_text.splitlines()
    status = [i for i, row in enumerate(rows) if " status: " in row]
    kept = [row for i, row in enumerate(rows) if " status: " not in row or i == status[-1]]
    dropped = len(status) - 1 if status else 0
    note = [f"({dropped} older status lines left out)"] if dropped else []
    return "\n".join(note + kept[-lines:])


class Probe:
    """A client session on the host, connected to a router container by its private address.
    Collects fused grids, reliability reports and liveliness, with receive times."""

    def __init__(self, endpoint: str, secure: Path | None = None) -> None:
        try:
            from cp_schemas import keys
            from cp_schemas.bus import Bus, BusConfig
        except ImportError as e:  # the host venv has not got the contract
            raise Pending(f"host venv cannot import cp_schemas: {e}") from e
        self.keys = keys
        self.endpoint = endpoint
        # with a locked bus: the recorder's identity, no host-name check (a container's address)
        self.bus = Bus(
            BusConfig(mode="client", connect=[endpoint], multicast=False, secure=secure, verify_names=secure is None)
        )
        self.grids = self.bus.subscribe(keys.all_of(SCENARIO, "grid"), maxsize=100000)
        self.reports = self.bus.subscribe(keys.all_of(SCENARIO, "reliability"), maxsize=100000)
        self.alive = self.bus.watch_alive(SCENARIO)
        self.grid_log: list[tuple[float, list[int]]] = []  # (monotonic, header.agents)
        self.grid_msgs: list | None = None  # set to a list to keep every fused grid message too
        self.grid_seqs: list[int] = []  # header.seq of every fused grid, in arrival order
        self.report_log: list[tuple[float, object]] = []  # (monotonic, ReliabilityReport)
        self.presence: list[tuple[float, str, str, bool]] = []  # (monotonic, role, ident, alive)

    def pump(self) -> None:
        """Drain the inboxes. Times are when Zenoh handed the sample over (recv_ns, wall clock),
        mapped onto time.monotonic(), so a sample that waited in the inbox keeps its own time."""
        now, wall = time.monotonic(), time.time_ns()

        def when(r) -> float:
            return now - (wall - r.recv_ns) / 1e9

        for r in self.grids.drain():
            if r.msg is not None:
                self.grid_log.append((when(r), list(r.msg.header.agents)))
                self.grid_seqs.append(r.msg.header.seq)
                if self.grid_msgs is not None:
                    self.grid_msgs.append(r.msg)
        for r in self.reports.drain():
            if r.msg is not None:
                self.report_log.append((when(r), r.msg))
        while (ev := self.alive.get(timeout=0)) is not None:
            self.presence.append((now, ev.role, ev.ident, ev.alive))

    def grids_since(self, t: float) -> list[list[int]]:
        self.pump()
        return [a for (ts, a) in self.grid_log if ts >= t]

    def reports_since(self, t: float) -> list:
        self.pump()
        return [m for (ts, m) in self.report_log if ts >= t]

    def collect(self, seconds: float) -> float:
        t = time.monotonic()
        while time.monotonic() - t < seconds:
            self.pump()
            time.sleep(0.1)
        return t

    def agent_alive(self, station: int) -> bool | None:
        """Liveliness of an agent as seen on the bus (None: never seen)."""
        self.pump()
        state = None
        for _, role, ident, alive in self.presence:
            if role == "agent" and ident.split("-")[-1] == str(station):
                state = alive
        return state

    def close(self) -> None:
        try:
            self.bus.close()
        except Exception:
            pass


def stop_recorder_and_read(h: HarnessLike, stack: Stack, after_ns: int | None = None) -> dict[str, dict]:
    stack.compose("stop", "-t", "15", "recorder")
    dest = h.work / f"{stack.project}.mcap"
    stack.copy_out("recorder", "/data/run.mcap", dest)
    return read_mcap(dest, after_ns)


def topic_count(topics: dict[str, dict], kind: str, ident: object | None = None) -> int:
    pat = re.compile(rf"^cp/{re.escape(SCENARIO)}/{kind}(/{ident if ident is not None else '[^/]+'})?$")
    return sum(t["count"] for name, t in topics.items() if pat.match(name))


ALL = ["router", "sim", "fusion", "recorder", *[f"agent{i}" for i in AGENTS]]
