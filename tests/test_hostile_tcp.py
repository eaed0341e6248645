"""The real-vehicle TCP input under hostile clients (Why 6): past the connection cap clients are
closed and counted, idle ones are timed out, and running out of file descriptors (EMFILE)
pauses accepting instead of ending it; the vehicle's own feed goes on throughout."""

from __future__ import annotations

import json
import os
import re
import resource
import socket
import time

from conftest import console, free_port

from cp_agent.real.synth import local_track
from cp_schemas import keys

SCEN = "realtcp"


def _status(procs, p) -> str:
    lines = [ln for ln in procs.output(p).splitlines() if "real in=" in ln]
    return lines[-1] if lines else ""


def _wait(procs, p, pattern: str, timeout: float = 15.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        st = _status(procs, p)
        if re.search(pattern, st):
            return st
        assert p.poll() is None, procs.output(p)
        time.sleep(0.1)
    raise AssertionError(f"{pattern!r} never in status: {_status(procs, p)}\n{procs.output(p)[-3000:]}")


def _send_track(port: int, sid_track: list[dict]) -> None:
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(b"".join((json.dumps(r) + "\n").encode() for r in sid_track))


def _agent(procs, router, sid: int, port: int, *extra: str):
    p = procs.start(
        console("cp-agent"),
        "--scenario",
        SCEN,
        "--station-id",
        str(sid),
        "--source",
        "real",
        "--input",
        f"tcp:{port}",
        "--connect",
        router,
        "--mode",
        "client",
        "--status-every",
        "0.3",
        *extra,
        name=f"tcp{sid}",
    )
    deadline = time.monotonic() + 20
    while "real vehicle input: tcp" not in procs.output(p):
        assert p.poll() is None and time.monotonic() < deadline, procs.output(p)
        time.sleep(0.1)
    return p


def test_tcp_input_survives_running_out_of_descriptors_and_times_out_idle_clients(bus, router, procs):
    sid, port = 130, free_port()
    inbox = bus.subscribe(keys.cpm(SCEN, sid), maxsize=1000)
    p = _agent(procs, router, sid, port, "--tcp-max-clients", "400", "--tcp-idle-s", "1.0", "--max-future-ms", "5000")
    limit = len(os.listdir(f"/proc/{p.pid}/fd")) + 6  # like a low `ulimit -n`: room for 6 more sockets
    resource.prlimit(p.pid, resource.RLIMIT_NOFILE, (limit, limit))
    hogs = []
    for _ in range(40):  # clients that connect at once and hold their sockets, sending nothing
        s = socket.socket()
        s.setblocking(False)
        s.connect_ex(("127.0.0.1", port))
        hogs.append(s)
    _wait(procs, p, r"tcp_emfile: \d+")
    _wait(procs, p, r"tcp_idle: \d+")  # the idle ones are closed after 1 s ...
    for s in hogs:
        s.close()
    track = local_track(n=20, t0_ns=time.time_ns())
    _send_track(port, track)  # ... and the accept loop is still alive: a real feed gets through
    got = []
    deadline = time.monotonic() + 15
    while len(got) < 20 and time.monotonic() < deadline:
        r = inbox.get(timeout=0.2)
        if r is not None and r.ok:
            got.append(r.msg)
    assert len(got) == 20, (len(got), _status(procs, p))
    assert p.poll() is None


def test_tcp_input_closes_clients_beyond_the_cap(router, procs):
    port = free_port()
    p = _agent(procs, router, 131, port, "--tcp-max-clients", "3")
    held = [socket.create_connection(("127.0.0.1", port), timeout=2) for _ in range(3)]
    time.sleep(0.3)
    extra = socket.create_connection(("127.0.0.1", port), timeout=2)
    extra.settimeout(3)
    assert extra.recv(1) == b""  # closed by the server at once
    _wait(procs, p, r"tcp_refused: 1")
    held[0].close()
    time.sleep(0.3)
    again = socket.create_connection(("127.0.0.1", port), timeout=2)  # a freed slot is usable again
    again.settimeout(0.5)
    try:
        assert again.recv(1) == b"", "should have timed out: the connection is open"
    except TimeoutError:
        pass
    assert "tcp_refused: 1}" in _status(procs, p) or "tcp_refused: 1," in _status(procs, p)
    for s in held[1:] + [extra, again]:
        s.close()
