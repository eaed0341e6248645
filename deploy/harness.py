"""deploy/harness: the dockerised multi-host test harness (run it as `deploy/harness`).

One command: builds the base image, wheelhouse and cp-hybrid image (each cached), then runs
each scenario on its own compose project (unique name, private internal networks), checks from
outside the containers (the bus, from this host, and the recorder's MCAP file, copied out),
tears every container, network and volume it made down again, even on failure or Ctrl-C, and
prints each scenario's result and timing. Exit status: 0 all passed (pending ones allowed
unless --strict), 1 a scenario failed, 2 the build failed.

    deploy/harness                       # build + every scenario
    deploy/harness --list                # scenario names and what each needs
    deploy/harness -s image-smoke        # some scenarios only (comma-separated or repeated)
    deploy/harness --build-only          # just the (cached) build, with timings
    deploy/harness --keep                # leave the stacks up for inspection (cleanup: --cleanup)

Scenarios are the list SCENARIOS at the end of this file; add one by writing a function
`def scn_name(h: Harness) -> str` (return a one-line detail, raise Fail/Pending) and a
Scenario(...) entry naming the console scripts it needs. A scenario whose entry points are not
importable in the image yet is reported PENDING, not run.
"""

from __future__ import annotations

import argparse
import atexit
import hashlib
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

DEPLOY = Path(__file__).resolve().parent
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


def run(cmd: list[str], *, check: bool = True, timeout: float | None = 600, env: dict | None = None,
        quiet: bool = False, cwd: Path | None = None) -> subprocess.CompletedProcess:
    if not quiet:
        log("$ " + " ".join(cmd))
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=cwd,
                       env={**os.environ, **(env or {})})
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


# ---------------------------------------------------------------------------------------------
# docker / compose
# ---------------------------------------------------------------------------------------------

def compose_base() -> list[str]:
    if run(["docker", "compose", "version"], check=False, quiet=True).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    raise SystemExit("harness: neither `docker compose` nor `docker-compose` works")


class Cleanup:
    """Everything this run created, removed again at exit, on failure and on signals."""

    def __init__(self) -> None:
        self.stacks: list[Stack] = []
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


class Stack:
    """One compose project: compose.yaml (+ overrides) under a unique project name."""

    def __init__(self, h: Harness, name: str, extra_files: Iterable[str] = (), env: dict | None = None) -> None:
        self.h = h
        self.project = re.sub(r"[^a-z0-9_-]", "", f"cph{RUN_ID}-{name}".lower())
        self.files = ["compose.yaml", "compose.harness.yaml", *extra_files]
        self.env = {"CP_IMAGE": h.image, "CP_SCENARIO": SCENARIO,
                    "COMPOSE_PROJECT_NAME": self.project, **(env or {})}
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

    def dump_logs(self, services: Iterable[str]) -> str:
        return "\n".join(f"--- {s} ---\n{self.logs(s, 15)}" for s in services)


# ---------------------------------------------------------------------------------------------
# looking from outside: the bus (from this host) and the recorder's MCAP file
# ---------------------------------------------------------------------------------------------

class Probe:
    """A client session on the host, connected to a router container by its private address.
    Collects fused grids, reliability reports and liveliness, with receive times."""

    def __init__(self, endpoint: str) -> None:
        try:
            from cp_schemas import keys
            from cp_schemas.bus import Bus, BusConfig
        except ImportError as e:  # the host venv has not got the contract
            raise Pending(f"host venv cannot import cp_schemas: {e}") from e
        self.keys = keys
        self.endpoint = endpoint
        self.bus = Bus(BusConfig(mode="client", connect=[endpoint], multicast=False))
        self.grids = self.bus.subscribe(keys.all_of(SCENARIO, "grid"), maxsize=100000)
        self.reports = self.bus.subscribe(keys.all_of(SCENARIO, "reliability"), maxsize=100000)
        self.alive = self.bus.watch_alive(SCENARIO)
        self.grid_log: list[tuple[float, list[int]]] = []      # (monotonic, header.agents)
        self.report_log: list[tuple[float, object]] = []       # (monotonic, ReliabilityReport)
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


def read_mcap(path: Path, after_ns: int | None = None) -> dict[str, dict]:
    """Topic -> {count, first_ns, last_ns, schema, after} of a recorder file (after: messages
    logged after after_ns); Fail if unreadable."""
    from mcap.reader import make_reader
    topics: dict[str, dict] = {}
    try:
        with open(path, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                t = topics.setdefault(channel.topic, {"count": 0, "first_ns": message.log_time,
                                                      "last_ns": message.log_time,
                                                      "schema": schema.name if schema else "", "after": 0})
                t["count"] += 1
                if after_ns is not None and message.log_time > after_ns:
                    t["after"] += 1
                t["last_ns"] = max(t["last_ns"], message.log_time)
    except Exception as e:
        raise Fail(f"{path.name} is not a readable MCAP file: {type(e).__name__}: {e}") from e
    return topics


def median(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


# ---------------------------------------------------------------------------------------------
# build: base image, wheelhouse, image (each cached)
# ---------------------------------------------------------------------------------------------

@dataclass
class Result:
    name: str
    status: str          # PASS FAIL PENDING SKIP
    seconds: float
    detail: str = ""


@dataclass
class Scenario:
    name: str
    fn: Callable[[Harness], str]
    needs: list[str]
    about: str


class WheelServer:
    """The wheelhouse as a pip find-links page on 127.0.0.1 for the length of a docker build."""

    def __init__(self, directory: Path, port: int = 0) -> None:
        self.directory = directory
        self.port = port

    def __enter__(self) -> str:
        import functools
        import http.server
        import threading

        class Quiet(http.server.SimpleHTTPRequestHandler):
            def log_message(self, *a: object) -> None:
                pass

        handler = functools.partial(Quiet, directory=str(self.directory))
        try:
            self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", self.port), handler)
        except OSError:  # taken: any port (the dependency layer is rebuilt, correctly)
            self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/"

    def __exit__(self, *exc: object) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


class Harness:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.keep = args.keep
        self.compose = compose_base()
        self.image = ""
        self.build_times: list[tuple[str, float, str]] = []
        self.ready: dict[str, str] = {}   # entry point -> "" if importable else why not
        self.work = Path(tempfile.mkdtemp(prefix=f"cph-{RUN_ID}-", dir=str(CACHE)))

    # -- build ---------------------------------------------------------------------------------
    def build(self) -> None:
        for step, flag in (("base image", "--base-only"), ("wheelhouse", "--wheels-only")):
            t = time.monotonic()
            p = run([str(DEPLOY / "build-base"), flag] + (["--force"] if self.args.rebuild else []), timeout=1800)
            if flag == "--base-only":
                cached = "cached" if "(cached)" in p.stderr else "built"
            else:
                deps = "deps cached" if "up to date (cached" in p.stderr else "deps downloaded"
                proj = "project wheel cached" if "project wheel is up to date" in p.stderr else "project wheel built"
                cached = f"{deps}, {proj}"
            self.build_times.append((step, time.monotonic() - t, cached))
        base = (CACHE / "base-image.tag").read_text().strip()
        t = time.monotonic()
        self.image, cached = self.build_image(base)
        self.build_times.append(("cp-hybrid image", time.monotonic() - t, cached))
        self.ready = self.probe_entry_points()

    def build_image(self, base: str) -> tuple[str, str]:
        wh = sorted((CACHE / "wheelhouse").glob("*.whl"))
        pw = sorted((CACHE / "project-wheel").glob("cp_hybrid-*.whl"))
        if not wh or not pw:
            raise Fail("wheelhouse or project wheel missing after build-base")
        h = hashlib.sha256()
        for part in ((DEPLOY / "Dockerfile").read_bytes(), base.encode(),
                     (CACHE / "wheelhouse.stamp").read_bytes(), "\n".join(p.name for p in wh).encode(),
                     (CACHE / "project-wheel" / ".source-hash").read_bytes(), self.scenarios_hash().encode()):
            h.update(part)
        tag = f"cp-hybrid:h-{h.hexdigest()[:12]}"
        if not self.args.rebuild and run(["docker", "image", "inspect", tag], check=False, quiet=True).returncode == 0:
            log(f"image {tag} exists (cached)")
            run(["docker", "tag", tag, "cp-hybrid:harness"], quiet=True)
            return tag, "cached"
        # A small, clean build context: the project wheel, the sources, the scenario files; never
        # the repo's .venv or caches. The dependency wheels are served to the build over HTTP
        # on loopback (docker build --network host), so none of them is copied into a layer.
        ctx = CACHE / "context"
        shutil.rmtree(ctx, ignore_errors=True)
        (ctx / "deploy").mkdir(parents=True)
        shutil.copytree(CACHE / "project-wheel", ctx / "project-wheel")
        shutil.copy2(DEPLOY / "Dockerfile", ctx / "deploy" / "Dockerfile")
        shutil.copytree(DEPLOY / "no-wheelhouse", ctx / "deploy" / "no-wheelhouse")
        ign = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
        shutil.copy2(ROOT / "pyproject.toml", ctx / "pyproject.toml")   # the dependency list
        (ctx / "README.md").write_text("installed from the project wheel\n")
        # The project arrives as its wheel: the source COPY steps get empty folders that never
        # change, so only the wheel's COPY and RUN are redone when the sources change.
        for d in ("cp_schemas", "cp_agent", "cp_fusion_server", "sim_bridge"):
            (ctx / d).mkdir()
        if (ROOT / "scenarios").is_dir():
            shutil.copytree(ROOT / "scenarios", ctx / "scenarios", ignore=ign)
        else:
            (ctx / "scenarios").mkdir()
        wheel_id = hashlib.sha256((CACHE / "wheelhouse.stamp").read_bytes()
                                  + "\n".join(p.name for p in wh).encode()).hexdigest()[:16]
        # A port that stays the same for the same wheelhouse keeps the URL build arg, and so the
        # dependency layer's cache key, stable between runs.
        with WheelServer(CACHE / "wheelhouse", 20000 + int(wheel_id[:8], 16) % 20000) as url:
            log(f"docker build -> {tag} (base {base}, wheels {url})")
            p = run(["docker", "build", "--network", "host", "--label", f"{LABEL}=1",
                     "-t", tag, "-t", "cp-hybrid:harness", "-f", str(ctx / "deploy" / "Dockerfile"),
                     "--build-arg", f"BASE_IMAGE={base}", "--build-arg", f"WHEELHOUSE_URL={url}",
                     "--build-arg", f"WHEELHOUSE_ID={wheel_id}", "--build-arg", "PROJECT_WHEEL=project-wheel",
                     str(ctx)], check=False, timeout=1800)
        (CACHE / "image-build.log").write_text(p.stdout + p.stderr)
        shutil.rmtree(ctx, ignore_errors=True)
        if p.returncode != 0:
            raise Fail(f"docker build failed; see {CACHE / 'image-build.log'}\n{p.stdout[-3000:]}{p.stderr[-2000:]}")
        self.prune_images(keep=tag)
        return tag, "built"

    @staticmethod
    def prune_images(keep: str, n_keep: int = 2) -> None:
        """Old harness images (cp-hybrid:h-*) beyond the newest few go; layers they share stay."""
        r = run(["docker", "images", "--filter", f"label={LABEL}=1", "--format", "{{.Repository}}:{{.Tag}}\t{{.CreatedAt}}"],
                check=False, quiet=True)
        tags = [line.split("\t") for line in r.stdout.splitlines() if line.startswith("cp-hybrid:h-")]
        tags.sort(key=lambda x: x[1], reverse=True)
        old = [t for t, _ in tags if t != keep][n_keep - 1:]
        if old:
            run(["docker", "rmi", *old], check=False, quiet=True)
        run(["docker", "image", "prune", "-f", "--filter", f"label={LABEL}=1"], check=False, quiet=True)

    @staticmethod
    def scenarios_hash() -> str:
        h = hashlib.sha256()
        for p in sorted((ROOT / "scenarios").rglob("*")):
            if p.is_file() and "__pycache__" not in p.parts:
                h.update(p.relative_to(ROOT).as_posix().encode() + p.read_bytes())
        return h.hexdigest()

    def docker_run(self, *cmd: str, extra: Iterable[str] = (), timeout: float = 300) -> subprocess.CompletedProcess:
        """A throwaway container of the image, labelled with this run (swept at exit)."""
        return run(["docker", "run", "--rm", "--label", f"{LABEL}=1", "--label", RUN_LABEL,
                    "--network", "none", *extra, self.image, *cmd], check=False, timeout=timeout)

    def probe_entry_points(self) -> dict[str, str]:
        """Which console scripts can start in the image (module importable, main present)."""
        code = (
            "import json, importlib.metadata as md\n"
            "out = {}\n"
            f"for name in {ENTRY_POINTS!r}:\n"
            "    eps = [e for e in md.entry_points(group='console_scripts') if e.name == name]\n"
            "    if not eps: out[name] = 'no such console script'; continue\n"
            "    try: eps[0].load(); out[name] = ''\n"
            "    except Exception as e: out[name] = f'{type(e).__name__}: {e}'\n"
            "print(json.dumps(out))\n")
        p = self.docker_run("python", "-c", code)
        try:
            return json.loads(p.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            return dict.fromkeys(ENTRY_POINTS, f"probe failed: {p.stderr[-300:]}")

    # -- scenarios ---------------------------------------------------------------------------
    def run_scenarios(self, selected: list[Scenario]) -> list[Result]:
        results = []
        for sc in selected:
            missing = {n: self.ready.get(n, "?") for n in sc.needs if self.ready.get(n, "?") != ""}
            if missing:
                why = "; ".join(f"{n}: {w}" for n, w in missing.items())
                results.append(Result(sc.name, "PENDING", 0.0, f"needs {', '.join(missing)} ({why[:200]})"))
                log(f"scenario {sc.name}: PENDING ({why[:200]})")
                continue
            log(f"scenario {sc.name}: start")
            t = time.monotonic()
            try:
                detail = sc.fn(self)
                results.append(Result(sc.name, "PASS", time.monotonic() - t, detail))
            except Pending as e:
                results.append(Result(sc.name, "PENDING", time.monotonic() - t, str(e)))
            except Fail as e:
                results.append(Result(sc.name, "FAIL", time.monotonic() - t, str(e)))
            except Exception as e:
                results.append(Result(sc.name, "FAIL", time.monotonic() - t, f"{type(e).__name__}: {e}"))
            finally:
                for s in list(CLEANUP.stacks):
                    s.down()
            r = results[-1]
            log(f"scenario {sc.name}: {r.status} in {r.seconds:.1f} s — {r.detail.splitlines()[0] if r.detail else ''}")
        return results

    # -- stack helpers shared by the end-to-end scenarios -----------------------------------------
    def stack(self, name: str, extra_files: Iterable[str] = (), env: dict | None = None) -> Stack:
        return Stack(self, name, extra_files, env)

    def probe(self, stack: Stack, service: str = "router", net: str = "core") -> Probe:
        p = Probe(f"tcp/{stack.ip(service, net)}:7447")
        return p

    def wait_grids(self, stack: Stack, probe: Probe, agents: set[int], timeout: float, since: float | None = None,
                   services: Iterable[str] = ()) -> float:
        """Wait until a fused grid whose header lists (at least) these agents arrives."""
        t = time.monotonic() if since is None else since
        try:
            _, dt = wait_for(f"a fused grid from agents {sorted(agents)}",
                             lambda: any(agents <= set(a) for a in probe.grids_since(t)), timeout)
        except Fail as e:
            seen = sorted({x for a in probe.grids_since(t) for x in a})
            raise Fail(f"{e} (grids seen: {len(probe.grids_since(t))}, agents in them: {seen})\n"
                       + stack.dump_logs(services or ["fusion", "sim", "agent1"])) from e
        # Seconds from t to the first such grid (by its receive time, not by when we polled).
        return next((x - t for x, a in probe.grid_log if x >= t and agents <= set(a)), dt)


def stop_recorder_and_read(h: Harness, stack: Stack, after_ns: int | None = None) -> dict[str, dict]:
    stack.compose("stop", "-t", "15", "recorder")
    dest = h.work / f"{stack.project}.mcap"
    stack.copy_out("recorder", "/data/run.mcap", dest)
    return read_mcap(dest, after_ns)


def topic_count(topics: dict[str, dict], kind: str, ident: object | None = None) -> int:
    pat = re.compile(rf"^cp/{re.escape(SCENARIO)}/{kind}(/{ident if ident is not None else '[^/]+'})?$")
    return sum(t["count"] for name, t in topics.items() if pat.match(name))


ALL = ["router", "sim", "fusion", "recorder", *[f"agent{i}" for i in AGENTS]]


# ---------------------------------------------------------------------------------------------
# the scenarios
# ---------------------------------------------------------------------------------------------

def scn_image_smoke(h: Harness) -> str:
    """The image starts, every entry point answers --help, the native pieces load."""
    checks = {
        "imports": ["python", "-c", "import libsumo, zenoh, cv2, numpy, mcap, pydantic, sumolib, json5; "
                    "print('libsumo', libsumo.__file__ is not None, 'zenoh', zenoh.__version__ if hasattr(zenoh,'__version__') else '?')"],
        "sumo --version": ["sumo", "--version"],
        "tc (iproute2)": ["tc", "-V"],
        "project": ["python", "-c", "import cp_schemas, cp_agent, cp_fusion_server, sim_bridge"],
        "scenario files": ["sh", "-c", f"test -d /opt/cp-hybrid/scenarios/{SCENARIO} && ls /opt/cp-hybrid/scenarios/{SCENARIO}"],
    }
    bad, ok = [], []
    for name, cmd in checks.items():
        p = h.docker_run(*cmd)
        (ok if p.returncode == 0 else bad).append(name if p.returncode == 0 else f"{name}: {(p.stderr or p.stdout).strip()[-300:]}")
    pending = []
    for ep in ENTRY_POINTS:
        if h.ready.get(ep) != "":
            pending.append(f"{ep} ({h.ready.get(ep)})")
            continue
        p = h.docker_run(ep, "--help")
        if p.returncode == 0 and "usage" in p.stdout.lower():
            ok.append(f"{ep} --help")
        else:
            bad.append(f"{ep} --help: rc {p.returncode} {(p.stderr or p.stdout).strip()[-300:]}")
    size = run(["docker", "image", "inspect", "-f", "{{.Size}}", h.image], quiet=True).stdout.strip()
    if bad:
        raise Fail("; ".join(bad))
    detail = f"{len(ok)} checks ok, image {int(size) / 1e6:.0f} MB"
    if pending:
        detail += f"; entry points not importable yet: {', '.join(pending)}"
        if h.args.strict:
            raise Fail(detail)
    return detail


def scn_e2e(h: Harness) -> str:
    """Fused grids arrive from every agent, and the fused coverage is above ego-only."""
    s = h.stack("e2e")
    s.up("router", "sim", "fusion", "recorder", "agent1")
    probe = h.probe(s)
    try:
        t_first = h.wait_grids(s, probe, {1}, timeout=120)
        t = probe.collect(8)
        ego = [r.fov_coverage for r in probe.reports_since(t) if set(r.header.agents) == {1}]
        if not ego:
            raise Fail("no reliability report with agent 1 alone")
        s.up(*[f"agent{i}" for i in AGENTS[1:]])
        t_all = h.wait_grids(s, probe, set(AGENTS), timeout=90)
        t = probe.collect(8)
        full = [r.fov_coverage for r in probe.reports_since(t) if set(AGENTS) <= set(r.header.agents)]
        if not full:
            raise Fail("no reliability report listing all six agents")
        if not median(full) > median(ego):
            raise Fail(f"fused coverage {median(full):.3f} is not above ego-only {median(ego):.3f}")
        topics = stop_recorder_and_read(h, s)
        missing = [i for i in AGENTS if topic_count(topics, "cpm", i) == 0]
        if missing or topic_count(topics, "grid") == 0:
            raise Fail(f"recording lacks cpm from {missing} or grids; topics: {sorted(topics)[:20]}")
        return (f"first grid {t_first:.1f} s, all six {t_all:.1f} s; coverage ego-only {median(ego):.3f} -> "
                f"fused {median(full):.3f}; mcap {sum(t['count'] for t in topics.values())} msgs, "
                f"{topic_count(topics, 'grid')} grids")
    finally:
        probe.close()


def netem_available(h: Harness) -> bool:
    p = h.docker_run("tc", "qdisc", "add", "dev", "lo", "root", "netem", "delay", "1ms",
                     extra=["--cap-add", "NET_ADMIN"])
    return p.returncode == 0


def scn_netem_delay(h: Harness) -> str:
    """+200 ms on agent1's link: its CPM age at the fusion server rises by that much."""
    added = 200.0
    use_netem = netem_available(h)
    env = {} if use_netem else {"AGENT1_CONNECT": "tcp/link1:7447"}
    s = h.stack("delay", env=env)
    s.up("router", *(["link1"] if not use_netem else []), "sim", "fusion", *[f"agent{i}" for i in AGENTS])
    probe = h.probe(s)
    try:
        h.wait_grids(s, probe, set(AGENTS), timeout=150)

        def ages(t: float) -> dict[int, float]:
            per: dict[int, list[float]] = {}
            for r in probe.reports_since(t):
                for a in r.agents:
                    per.setdefault(a.station_id, []).append(a.age_ms)
            return {k: median(v) for k, v in per.items()}

        stale0 = max((r.inputs.stale for r in probe.reports_since(0)), default=0)
        before = ages(probe.collect(10))
        def set_delay(ms: float) -> None:
            if use_netem:
                s.exec("agent1", "tc", "qdisc", "replace", "dev", "eth0", "root", "netem", "delay", f"{ms:.0f}ms")
            else:
                s.exec("link1", "sh", "-c", f"echo {ms:.0f} > /tmp/delay_ms")

        set_delay(added)
        time.sleep(3)
        after = ages(probe.collect(10))
        stale1 = max((r.inputs.stale for r in probe.reports_since(0)), default=0)
        if 1 not in before or 1 not in after:
            raise Fail(f"no age readings for agent 1 (before {before}, after {after})")
        rise = after[1] - before[1]
        others = [after[i] - before[i] for i in AGENTS[1:] if i in before and i in after]
        how = "tc netem" if use_netem else "delay forwarder (no sch_netem in this kernel)"
        detail = (f"{how}: agent1 age {before[1]:.0f} -> {after[1]:.0f} ms (+{rise:.0f}), others "
                  f"{median(others):+.0f} ms; stale count {stale0} -> {stale1}")
        if not (added - 60 <= rise <= added + 80):
            raise Fail(f"agent1's age rose by {rise:.0f} ms, expected {added:.0f} ms ± 60/80; {detail}")
        if others and abs(median(others)) > 50:
            raise Fail(f"the other agents' age moved too: {detail}")
        # Stale-data handling (cp-fusion --max-age-ms, default 500: "CPMs older than this are
        # stale" and are left out of the fusion step). +200 ms stays under it; push agent1 past
        # it and back, and check that it drops out of the fused inputs and returns.
        max_age = 500.0
        set_delay(max_age + 300)
        time.sleep(2)
        t = probe.collect(5)
        grids = probe.grids_since(t)
        ages1 = [a.age_ms for r in probe.reports_since(t) for a in r.agents if a.station_id == 1]
        pattern = "".join("1" if 1 in a else "." for a in grids)
        with1 = sum(1 for a in grids if 1 in a)
        others_in = sum(1 for a in grids if set(AGENTS[1:]) <= set(a))
        stale2 = max((r.inputs.stale for r in probe.reports_since(t)), default=0)
        set_delay(0)
        t = time.monotonic()
        _, dt_back = wait_for("agent1 back in the fused inputs", lambda: any(1 in a for a in probe.grids_since(t)), 15)
        detail += (f"; at +{max_age + 300:.0f} ms (> max age {max_age:.0f}) agent1 in {with1}/{len(grids)} "
                   f"grids (others in {others_in}), stale count {stale2}; back {dt_back:.1f} s after the delay went")
        if with1 > 0.2 * len(grids):
            detail += (f"\n  agent1 in grid (1) or not (.) over time: {pattern}\n  agent1 age_ms in reports: "
                       f"{[round(x) for x in ages1][:60]}")
        if not grids or with1 > 0.2 * len(grids) or stale2 <= stale1:
            raise Fail(f"stale CPMs of agent1 were not left out as documented: {detail}")
        return detail
    finally:
        probe.close()


def scn_agent_loss(h: Harness) -> str:
    """Kill agent3, cut agent4 off the network: each noticed, grids continue, both rejoin."""
    s = h.stack("loss")
    s.up(*ALL)
    probe = h.probe(s)
    bound = 5.0   # stated bound: lease 1 s + a fusion step or two

    def gone(station: int, t: float):
        return any(station in r.inputs.agents_gone and station not in r.inputs.agents_alive
                   for r in probe.reports_since(t))

    def back(station: int, t: float):
        """Fused again (in a grid's header) and reported alive again, both after t."""
        return (any(station in set(a) for a in probe.grids_since(t))
                and any(station in r.inputs.agents_alive and station not in r.inputs.agents_gone
                        for r in probe.reports_since(t)))

    try:
        h.wait_grids(s, probe, set(AGENTS), timeout=150)
        out = []
        t = time.monotonic()
        run(["docker", "kill", s.cid("agent3")])
        _, dt = wait_for("the server to report agent 3 gone", lambda: gone(3, t), bound)
        live = probe.agent_alive(3)
        out.append(f"kill agent3: reported gone in {dt:.1f} s (liveliness {'dropped' if live is False else live})")
        t = time.monotonic()
        run(["docker", "network", "disconnect", s.net("edge"), s.cid("agent4")])
        _, dt = wait_for("the server to report agent 4 gone", lambda: gone(4, t), bound + 2)
        out.append(f"cut agent4: gone in {dt:.1f} s")
        t = time.monotonic()
        _, _ = wait_for("grids to keep coming", lambda: len(probe.grids_since(t)) >= 3, 10)
        t = time.monotonic()
        run(["docker", "network", "connect", s.net("edge"), s.cid("agent4")])
        s.compose("start", "agent3")
        _, dt = wait_for("agents 3 and 4 back in the fused grid", lambda: back(3, t) and back(4, t), 60)
        out.append(f"both rejoined in {dt:.1f} s")
        return "; ".join(out)
    finally:
        probe.close()


def scn_router_restart(h: Harness) -> str:
    """Restart the router mid-run: every client reconnects, grids resume within the bound, the
    recorder's file stays readable."""
    bound = 20.0
    s = h.stack("restart")
    s.up(*ALL)
    probe = h.probe(s)
    try:
        h.wait_grids(s, probe, set(AGENTS), timeout=150)
        probe.collect(3)
        t_down = time.monotonic()
        s.compose("restart", "-t", "2", "router")
        t_up, t_up_wall_ns = time.monotonic(), time.time_ns()
        # The probe reconnects by address; a restarted container normally keeps it, but re-read.
        ip = s.ip("router", "core")
        if f"tcp/{ip}:7447" != probe.endpoint:
            probe.close()
            probe = h.probe(s)
        wait_for("grids after the restart", lambda: len(probe.grids_since(t_up)) > 0, bound)
        h.wait_grids(s, probe, set(AGENTS), timeout=bound, since=t_up)
        probe.collect(3)
        after_up = [(x, a) for x, a in probe.grid_log if x >= t_up]
        dt_any = after_up[0][0] - t_up
        dt_all = next(x for x, a in after_up if set(AGENTS) <= set(a)) - t_up
        # The longest silence in fused grids around the restart, as the host saw it.
        ts = [x for x, _ in probe.grid_log if x >= t_down - 5]
        gap = max((b - a for a, b in zip(ts, ts[1:])), default=float("nan"))
        topics = stop_recorder_and_read(h, s, after_ns=t_up_wall_ns)
        grids_after = sum(tt["after"] for n, tt in topics.items() if re.search(r"/grid/", n))
        if not grids_after:
            summary = {n: (tt["count"], tt["after"], round((tt["last_ns"] - t_up_wall_ns) / 1e9, 1))
                       for n, tt in sorted(topics.items())[:12]}
            raise Fail("the recording holds no grid after the restart (the recorder did not get data "
                       f"again?); topic: (count, after restart, last - restart s) {summary}\n"
                       + s.dump_logs(["recorder", "router"]))
        if not gap < bound:
            raise Fail(f"grids stopped for {gap:.1f} s (bound {bound:.0f} s)")
        return (f"router restart took {t_up - t_down:.1f} s; grids back {dt_any:.1f} s after it was up, "
                f"from all six agents {dt_all:.1f} s; longest grid gap {gap:.1f} s (bound {bound:.0f} s); "
                f"recording readable, {topic_count(topics, 'grid')} grids, {grids_after} after the restart")
    finally:
        probe.close()


def scn_two_routers(h: Harness) -> str:
    """Agents behind router A, fusion and recorder behind router B (B connects to A)."""
    s = h.stack("tworouters", extra_files=["compose.two-routers.yaml"])
    s.up("router", "router-b")
    # Compose merged `router` onto core too; take it off so fusion's data must cross B<->A.
    run(["docker", "network", "disconnect", s.net("core"), s.cid("router")])
    s.up(*ALL)
    probe_b = h.probe(s, "router-b", "core")
    probe_a = h.probe(s, "router", "edge")
    try:
        dt = h.wait_grids(s, probe_b, set(AGENTS), timeout=150, services=["fusion", "router-b", "router"])
        dt_a = h.wait_grids(s, probe_a, set(AGENTS), timeout=20, services=["fusion", "router-b", "router"])
        topics = stop_recorder_and_read(h, s)
        missing = [i for i in AGENTS if topic_count(topics, "cpm", i) == 0]
        if missing:
            raise Fail(f"recorder behind B lacks cpm from agents {missing}")
        return (f"grids with all six agents behind B after {dt:.1f} s, and back behind A after {dt_a:.1f} s more; "
                f"recorder behind B saw every agent")
    finally:
        probe_a.close()
        probe_b.close()


SCENARIOS: list[Scenario] = [
    Scenario("image-smoke", scn_image_smoke, [], "image starts; libsumo/zenoh/cv2/numpy/mcap/pydantic, sumo, tc; --help"),
    Scenario("e2e", scn_e2e, ENTRY_POINTS, "fused grids from every agent, coverage above ego-only, MCAP"),
    Scenario("netem-delay", scn_netem_delay, ["cp-router", "cp-sim", "cp-agent", "cp-fusion"],
             "+200 ms on agent1: CPM age at fusion rises by that"),
    Scenario("agent-loss", scn_agent_loss, ENTRY_POINTS, "kill one agent, cut another off; noticed, rejoin"),
    Scenario("router-restart", scn_router_restart, ENTRY_POINTS, "router restarted: clients reconnect, grids resume, MCAP readable"),
    Scenario("two-routers", scn_two_routers, ENTRY_POINTS, "agents behind A, fusion behind B, grids flow"),
]


# ---------------------------------------------------------------------------------------------

def report(h: Harness, results: list[Result]) -> None:
    print("\n== cp-hybrid harness ==")
    for step, sec, how in h.build_times:
        print(f"  build  {step:<16} {sec:7.1f} s  ({how})")
    if h.image:
        print(f"  image  {h.image}")
    for r in results:
        first, *rest = (r.detail or "").splitlines() or [""]
        print(f"  {r.status:<7} {r.name:<16} {r.seconds:7.1f} s  {first}")
        if r.status == "FAIL" and rest:
            print("\n".join("            " + x for x in rest[-25:]))
    print(f"  total {time.monotonic() - T0:.1f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="deploy/harness", description=__doc__.split("\n\n")[0])
    ap.add_argument("-s", "--scenario", action="append", default=[], help="scenario name(s); default: all")
    ap.add_argument("--list", action="store_true", help="list the scenarios and exit")
    ap.add_argument("--build-only", action="store_true")
    ap.add_argument("--rebuild", action="store_true", help="ignore every cache")
    ap.add_argument("--keep", action="store_true", help="do not tear the stacks down (debugging)")
    ap.add_argument("--strict", action="store_true", help="PENDING scenarios count as failures")
    ap.add_argument("--cleanup", action="store_true", help="remove everything labelled cp-hybrid.harness and exit")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args(argv)

    if args.list:
        for sc in SCENARIOS:
            print(f"{sc.name:<16} {sc.about}  [needs: {', '.join(sc.needs) or '-'}]")
        return 0
    if args.cleanup:
        for kind, rm in ((["ps", "-aq"], ["rm", "-f", "-v"]), (["network", "ls", "-q"], ["network", "rm"]),
                         (["volume", "ls", "-q"], ["volume", "rm", "-f"])):
            ids = run(["docker", *kind, "--filter", f"label={LABEL}"], check=False, quiet=True).stdout.split()
            ids += run(["docker", *kind, "--filter", f"label={LABEL}.run"], check=False, quiet=True).stdout.split()
            if ids:
                run(["docker", *rm, *sorted(set(ids))], check=False)
        return 0

    names = [n for arg in args.scenario for n in arg.split(",") if n]
    unknown = [n for n in names if n not in {s.name for s in SCENARIOS}]
    if unknown:
        ap.error(f"unknown scenario(s) {unknown}; try --list")
    selected = [s for s in SCENARIOS if not names or s.name in names]

    CACHE.mkdir(parents=True, exist_ok=True)
    h = Harness(args)

    def on_signal(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt(f"signal {signum}")
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, on_signal)

    def final_cleanup() -> None:
        if not CLEANUP.done:
            CLEANUP.done = True
            if not args.keep:
                CLEANUP.sweep()
            shutil.rmtree(h.work, ignore_errors=True)
    atexit.register(final_cleanup)

    results: list[Result] = []
    code = 0
    try:
        try:
            h.build()
        except Fail as e:
            results.append(Result("build", "FAIL", time.monotonic() - T0, str(e)))
            code = 2
        if code == 0 and not args.build_only:
            results += h.run_scenarios(selected)
    except KeyboardInterrupt as e:
        results.append(Result("interrupted", "FAIL", 0.0, str(e) or "Ctrl-C"))
        code = 130
    finally:
        final_cleanup()
    report(h, results)
    if args.json:
        args.json.write_text(json.dumps({"image": h.image, "build": h.build_times,
                                         "results": [r.__dict__ for r in results]}, indent=2))
    if code:
        return code
    bad = [r for r in results if r.status == "FAIL" or (args.strict and r.status == "PENDING")]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
