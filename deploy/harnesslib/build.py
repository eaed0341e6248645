"""The cached build (base image, wheelhouse, image) and the runner of scenarios (Harness)."""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path

from .base import (
    CACHE,
    CLEANUP,
    DEPLOY,
    ENTRY_POINTS,
    LABEL,
    ROOT,
    RUN_ID,
    RUN_LABEL,
    Fail,
    Pending,
    Result,
    Scenario,
    compose_base,
    log,
    run,
    wait_for,
)
from .stack import Probe, Stack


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
        self.ready: dict[str, str] = {}  # entry point -> "" if importable else why not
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
        for part in (
            (DEPLOY / "Dockerfile").read_bytes(),
            base.encode(),
            (CACHE / "wheelhouse.stamp").read_bytes(),
            "\n".join(p.name for p in wh).encode(),
            (CACHE / "project-wheel" / ".source-hash").read_bytes(),
            self.scenarios_hash().encode(),
        ):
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
        shutil.copy2(ROOT / "pyproject.toml", ctx / "pyproject.toml")  # the dependency list
        (ctx / "README.md").write_text("installed from the project wheel\n")
        # The project arrives as its wheel: the source COPY steps get empty folders that never
        # change, so only the wheel's COPY and RUN are redone when the sources change.
        for d in ("cp_schemas", "cp_agent", "cp_fusion_server", "sim_bridge"):
            (ctx / d).mkdir()
        if (ROOT / "scenarios").is_dir():
            shutil.copytree(ROOT / "scenarios", ctx / "scenarios", ignore=ign)
        else:
            (ctx / "scenarios").mkdir()
        wheel_id = hashlib.sha256(
            (CACHE / "wheelhouse.stamp").read_bytes() + "\n".join(p.name for p in wh).encode()
        ).hexdigest()[:16]
        # A port that stays the same for the same wheelhouse keeps the URL build arg, and so the
        # dependency layer's cache key, stable between runs.
        with WheelServer(CACHE / "wheelhouse", 20000 + int(wheel_id[:8], 16) % 20000) as url:
            log(f"docker build -> {tag} (base {base}, wheels {url})")
            p = run(
                [
                    "docker",
                    "build",
                    "--network",
                    "host",
                    "--label",
                    f"{LABEL}=1",
                    "-t",
                    tag,
                    "-t",
                    "cp-hybrid:harness",
                    "-f",
                    str(ctx / "deploy" / "Dockerfile"),
                    "--build-arg",
                    f"BASE_IMAGE={base}",
                    "--build-arg",
                    f"WHEELHOUSE_URL={url}",
                    "--build-arg",
                    f"WHEELHOUSE_ID={wheel_id}",
                    "--build-arg",
                    "PROJECT_WHEEL=project-wheel",
                    str(ctx),
                ],
                check=False,
                timeout=1800,
            )
        (CACHE / "image-build.log").write_text(p.stdout + p.stderr)
        shutil.rmtree(ctx, ignore_errors=True)
        if p.returncode != 0:
            raise Fail(f"docker build failed; see {CACHE / 'image-build.log'}\n{p.stdout[-3000:]}{p.stderr[-2000:]}")
        self.prune_images(keep=tag)
        return tag, "built"

    @staticmethod
    def prune_images(keep: str, n_keep: int = 2) -> None:
        """Old harness images (cp-hybrid:h-*) beyond the newest few go; layers they share stay."""
        r = run(
            [
                "docker",
                "images",
                "--filter",
                f"label={LABEL}=1",
                "--format",
                "{{.Repository}}:{{.Tag}}\t{{.CreatedAt}}",
            ],
            check=False,
            quiet=True,
        )
        tags = [line.split("\t") for line in r.stdout.splitlines() if line.startswith("cp-hybrid:h-")]
        tags.sort(key=lambda x: x[1], reverse=True)
        old = [t for t, _ in tags if t != keep][n_keep - 1 :]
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
        return run(
            [
                "docker",
                "run",
                "--rm",
                "--label",
                f"{LABEL}=1",
                "--label",
                RUN_LABEL,
                "--network",
                "none",
                *extra,
                self.image,
                *cmd,
            ],
            check=False,
            timeout=timeout,
        )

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
            "print(json.dumps(out))\n"
        )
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

    def wait_grids(
        self,
        stack: Stack,
        probe: Probe,
        agents: set[int],
        timeout: float,
        since: float | None = None,
        services: Iterable[str] = (),
    ) -> float:
        """Wait until a fused grid whose header lists (at least) these agents arrives."""
        t = time.monotonic() if since is None else since
        try:
            _, dt = wait_for(
                f"a fused grid from agents {sorted(agents)}",
                lambda: any(agents <= set(a) for a in probe.grids_since(t)),
                timeout,
            )
        except Fail as e:
            seen = sorted({x for a in probe.grids_since(t) for x in a})
            raise Fail(
                f"{e} (grids seen: {len(probe.grids_since(t))}, agents in them: {seen})\n"
                + stack.dump_logs(services or ["fusion", "sim", "agent1"])
            ) from e
        # Seconds from t to the first such grid (by its receive time, not by when we polled).
        return next((x - t for x, a in probe.grid_log if x >= t and agents <= set(a)), dt)
