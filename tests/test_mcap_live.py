"""Optional live view: cp-record --foxglove-ws serves the visual channels to a WebSocket
client speaking the Foxglove WebSocket protocol (a minimal client written here)."""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("foxglove.websocket", reason="foxglove-sdk not installed (optional live view)")

from cp_schemas import keys
from cp_schemas.bus import Bus, BusConfig
from sim_bridge.mcap_io import synth
from sim_bridge.processes import Proc, bus_args, free_port

BIN = Path(sys.executable).parent


def ws_connect(port: int, timeout: float = 10.0) -> socket.socket:
    deadline = time.monotonic() + timeout
    while True:
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            f"Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert b" 101 " in head.split(b"\r\n")[0], head
    return s


def _read_exact(s: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = s.recv(n - len(buf))
        if not chunk:
            raise EOFError
        buf += chunk
    return buf


def ws_frames(s: socket.socket, until: float):
    """Yield (opcode, payload) of server frames until the deadline."""
    while time.monotonic() < until:
        s.settimeout(max(0.1, until - time.monotonic()))
        try:
            b0, b1 = _read_exact(s, 2)
        except (TimeoutError, EOFError):
            return
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", _read_exact(s, 2))[0]
        elif n == 127:
            n = struct.unpack(">Q", _read_exact(s, 8))[0]
        yield b0 & 0x0F, _read_exact(s, n)


def test_live_view_advertises_visual_channels(router: str, tmp_path: Path) -> None:
    port = free_port()
    rec = Proc(
        [
            str(BIN / "cp-record"),
            "--out",
            str(tmp_path / "live.mcap"),
            "--keys",
            "cp/live/**",
            "--status-every",
            "0",
            "--foxglove-ws",
            f"127.0.0.1:{port}",
            *bus_args(router),
        ]
    )
    try:
        assert rec.wait_for("recording", 20), rec.stderr
        assert f"Foxglove live view on ws://127.0.0.1:{port}" in rec.stderr
        time.sleep(1.5)
        with Bus(BusConfig(mode="client", connect=[router])) as pub:
            t0 = time.time_ns()
            for i in range(5):
                pub.publish(keys.cpm("live", 1), synth.cpm(1, i, t0 + i), large=True)
                pub.publish(keys.grid("live"), synth.fused_grid(i, t0 + i, size=30), large=True)
                time.sleep(0.05)
            time.sleep(0.5)
            s = ws_connect(port)
            ops = {}
            for opcode, payload in ws_frames(s, time.monotonic() + 3.0):
                if opcode == 1:
                    m = json.loads(payload)
                    ops.setdefault(m["op"], []).append(m)
                    if "advertise" in ops:
                        break
            s.close()
    finally:
        assert rec.stop() == 0, rec.stderr
    assert "serverInfo" in ops, ops.keys()
    chans = {c["topic"]: c for m in ops["advertise"] for c in m["channels"]}
    assert chans["viz/live/grid/main"]["schemaName"] == "foxglove.Grid"
    assert chans["viz/live/agents"]["schemaName"] == "foxglove.SceneUpdate"
    assert chans["viz/live/tf"]["schemaName"] == "foxglove.FrameTransform"
    assert chans["viz/live/grid/main"]["encoding"] == "protobuf"  # the grid's cells, as bytes
    assert chans["viz/live/agents"]["encoding"] == "json"
    assert not any(t.startswith("cp/") for t in chans)  # raw channels are not served
