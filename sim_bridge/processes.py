"""Child processes on a loopback Zenoh router: started, watched line by line, stopped; for cp-bench and the tests."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bus_args(endpoint: str, mode: str = "peer") -> list[str]:
    return ["--mode", mode, "--connect", endpoint, "--no-multicast"]


class Proc:
    """A subprocess whose stderr is collected on a thread (so it never blocks) and can be
    waited on for a line."""

    def __init__(self, argv: list[str], **kw) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.argv = argv
        self.p = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=str(ROOT), **kw
        )
        self.err_lines: list[str] = []
        self.out_lines: list[str] = []
        self._cv = threading.Condition()
        threading.Thread(target=self._pump, args=(self.p.stderr, self.err_lines), daemon=True).start()
        threading.Thread(target=self._pump, args=(self.p.stdout, self.out_lines), daemon=True).start()

    def _pump(self, stream, sink) -> None:
        for line in stream:
            with self._cv:
                sink.append(line)
                self._cv.notify_all()
        with self._cv:
            self._cv.notify_all()

    @property
    def stderr(self) -> str:
        return "".join(self.err_lines)

    @property
    def stdout(self) -> str:
        return "".join(self.out_lines)

    def wait_for(self, text: str, timeout: float = 15.0) -> bool:
        end = time.monotonic() + timeout
        with self._cv:
            while True:
                if any(text in ln for ln in self.err_lines + self.out_lines):
                    return True
                left = end - time.monotonic()
                if left <= 0:
                    return False
                if self.p.poll() is not None:
                    self._cv.wait(0.3)  # last lines may still be on their way
                    return any(text in ln for ln in self.err_lines + self.out_lines)
                self._cv.wait(min(left, 0.2))

    def signal(self, sig: int) -> None:
        if self.p.poll() is None:
            self.p.send_signal(sig)

    def stop(self, timeout: float = 15.0) -> int:
        self.signal(signal.SIGINT)
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            return self.p.wait(5)

    def wait(self, timeout: float = 60.0) -> int:
        rc = self.p.wait(timeout)
        time.sleep(0.05)  # let the pump threads take the last lines
        return rc

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(5)


def module_argv(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


def start_router(port: int | None = None) -> tuple[Proc, str]:
    port = port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = Proc(
        module_argv(
            "cp_schemas.router_cli", "--mode", "router", "--listen", endpoint, "--no-multicast", "--status-every", "0"
        )
    )
    if not proc.wait_for("listening", 20):
        proc.kill()
        raise RuntimeError(f"router did not start: {proc.stderr}")
    return proc, endpoint
