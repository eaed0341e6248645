"""Input paths for a real vehicle: NDJSON on stdin, UDP datagrams, a TCP NDJSON stream, or
CPMs put on the Zenoh bus by the vehicle's own stack. Each reader runs on its own thread and
hands raw bytes to a handler; all checking happens in ``Intake``.

    stdin          one record per line; end of input ends the agent
    udp:PORT       one record per datagram (≤ 64 KiB), on --bind (default 127.0.0.1)
    tcp:PORT       NDJSON stream, clients one after another or at once: at most
                   ``max_clients`` at a time (more are closed at once, counted ``tcp_refused``),
                   each closed after ``idle_s`` without data (``tcp_idle``); when the process
                   is out of file descriptors (EMFILE) accepting pauses and resumes (``tcp_emfile``)
    zenoh          CPMs on cp/<scenario>/real/<station_id> (``real_key``), validated and forwarded
    ros2           ROS 2 topics (CDR) via rmw_zenoh or zenoh-bridge-ros2dds (``cp_agent.ros2.reader``)
    rosbag2:PATH   a recorded ROS 2 drive, sqlite3 or MCAP storage (``cp_agent.real.rosbag``)
"""

from __future__ import annotations

import errno
import logging
import socket
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, BinaryIO

if TYPE_CHECKING:
    from cp_schemas.geodesy import Origin

    from ..ros2.reader import Ros2Reader, Ros2Settings
    from .rosbag import BagReader, BagSettings

MAX_LINE = 256 * 1024

Handler = Callable[[bytes, str, str], None]
"""handler(payload, where, kind) with kind 'record' (NDJSON record) or 'cpm' (wire CPM), or a
rejection reason ('too_long', 'tcp_refused', 'tcp_idle', 'tcp_emfile') with a message as payload."""

OUT_OF_RESOURCES = {errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM}


def real_key(scenario: str, station_id: int) -> str:
    """Where a vehicle's own stack puts its CPMs for the adapter to check and forward."""
    from cp_schemas import keys

    return keys.real(scenario, station_id)


def parse_input(spec: str) -> tuple[str, int | None]:
    s = str(spec).strip().lower()
    if s.startswith("rosbag2:") and len(s) > len("rosbag2:"):
        return "rosbag2", None  # the path keeps its case: cp_agent.real.rosbag reads it from the spec
    if s in ("stdin", "-"):
        return "stdin", None
    if s in ("zenoh", "ros2"):
        return s, None
    kind, _, port = s.partition(":")
    if kind in ("udp", "tcp") and port.isdigit() and 0 <= int(port) < 65536:
        return kind, int(port)
    raise ValueError(f"--input {spec!r}: use stdin | udp:PORT | tcp:PORT | zenoh | ros2 | rosbag2:PATH")


class InputReader:
    kind = ""

    def __init__(self, handler: Handler, log: logging.Logger) -> None:
        self.handler = handler
        self.log = log
        self.eof = False
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.describe = self.kind

    def start(self) -> None:
        """Start the reading thread(s); each input kind has its own."""
        raise NotImplementedError

    def _spawn(self, fn, *a, name: str) -> None:
        t = threading.Thread(target=fn, args=a, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    def _lines(self, fh: BinaryIO, where: str) -> None:
        """Read NDJSON lines from ``fh`` (bounded line length) into the handler."""
        n = 0
        skipping = False
        while not self._stop.is_set():
            try:
                line = fh.readline(MAX_LINE + 1)
            except TimeoutError:
                self.handler(b"no data for too long: connection closed", where, "tcp_idle")
                break
            except (OSError, ValueError):
                break
            if not line:
                break
            if skipping:  # rest of an over-long line
                skipping = not line.endswith(b"\n")
                continue
            n += 1
            if len(line) > MAX_LINE and not line.endswith(b"\n"):
                skipping = True
                self.handler(b"", f"{where} line {n}", "too_long")
                continue
            if not line.strip():
                continue
            self.handler(line, f"{where} line {n}", "record")

    def close(self) -> None:
        self._stop.set()


class StdinReader(InputReader):
    kind = "stdin"

    def __init__(self, handler: Handler, log: logging.Logger, stream: BinaryIO | None = None) -> None:
        super().__init__(handler, log)
        self._stream = stream if stream is not None else sys.stdin.buffer

    def start(self) -> None:
        self._spawn(self._run, name="real-stdin")

    def _run(self) -> None:
        self._lines(self._stream, "stdin")
        self.log.info("real input: end of stdin")
        self.eof = True


class UdpReader(InputReader):
    kind = "udp"

    def __init__(self, handler: Handler, log: logging.Logger, bind: str, port: int) -> None:
        super().__init__(handler, log)
        self.sock = socket.socket(socket.AF_INET6 if ":" in bind else socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((bind, port))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.describe = f"udp {bind}:{self.port}"

    def start(self) -> None:
        self._spawn(self._run, name="real-udp")

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, peer = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                break
            self.handler(data, f"udp from {peer[0]}:{peer[1]}", "record")

    def close(self) -> None:
        super().close()
        self.sock.close()


class TcpReader(InputReader):
    kind = "tcp"

    def __init__(
        self,
        handler: Handler,
        log: logging.Logger,
        bind: str,
        port: int,
        *,
        max_clients: int = 16,
        idle_s: float = 30.0,
    ) -> None:
        super().__init__(handler, log)
        self.max_clients = max_clients
        self.idle_s = idle_s
        self._clients = threading.BoundedSemaphore(max_clients)
        self.sock = socket.socket(socket.AF_INET6 if ":" in bind else socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((bind, port))
        self.sock.listen(8)
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.describe = f"tcp {bind}:{self.port}"

    def start(self) -> None:
        self._spawn(self._accept, name="real-tcp")

    def _accept(self) -> None:
        """Accept until closed; never exits on a transient failure (out of descriptors:
        back off and retry, the clients already connected go on)."""
        while not self._stop.is_set():
            try:
                conn, peer = self.sock.accept()
            except TimeoutError:
                continue
            except OSError as err:
                if self._stop.is_set() or err.errno == errno.EBADF:
                    break
                if err.errno in OUT_OF_RESOURCES:
                    self.handler(f"accept failed: {err.strerror}; retrying".encode(), "tcp", "tcp_emfile")
                    time.sleep(0.1)
                continue  # ECONNABORTED and the like: that client only
            if not self._clients.acquire(blocking=False):
                conn.close()
                self.handler(
                    f"already {self.max_clients} clients: {peer[0]}:{peer[1]} closed".encode(), "tcp", "tcp_refused"
                )
                continue
            self.log.info("real input: tcp client %s:%d connected", peer[0], peer[1])
            try:
                self._spawn(self._serve, conn, peer, name=f"real-tcp-{peer[1]}")
            except RuntimeError:  # no thread to be had: same as out of descriptors
                self._clients.release()
                conn.close()
                self.handler(b"cannot start a thread for the client", "tcp", "tcp_emfile")

    def _serve(self, conn: socket.socket, peer) -> None:
        try:
            with conn:
                conn.settimeout(self.idle_s if self.idle_s > 0 else None)
                with conn.makefile("rb") as fh:
                    self._lines(fh, f"tcp {peer[0]}:{peer[1]}")
        finally:
            self._clients.release()
            self._threads = [t for t in self._threads if t.is_alive()]
        self.log.info("real input: tcp client %s:%d disconnected", peer[0], peer[1])

    def close(self) -> None:
        super().close()
        self.sock.close()


class ZenohReader(InputReader):
    kind = "zenoh"

    def __init__(self, handler: Handler, log: logging.Logger, bus, key: str) -> None:
        super().__init__(handler, log)
        self.key = key
        self._inbox = bus.subscribe(key, maxsize=1000, decode=False)
        self.describe = f"zenoh {key}"

    def start(self) -> None:
        self._spawn(self._run, name="real-zenoh")

    def _run(self) -> None:
        while not self._stop.is_set():
            r = self._inbox.get(timeout=0.2)
            if r is not None:
                self.handler(r.payload, f"zenoh {r.key}", "cpm")

    def close(self) -> None:
        super().close()
        self._inbox.close()


def make_reader(
    spec: str,
    handler: Handler,
    log: logging.Logger,
    *,
    bind: str = "127.0.0.1",
    bus=None,
    scenario: str = "roundabout",
    station_id: int = 0,
    stream: BinaryIO | None = None,
    ros2: Ros2Settings | None = None,
    origin: Origin | None = None,
    tcp_max_clients: int = 16,
    tcp_idle_s: float = 30.0,
    rosbag: BagSettings | None = None,
) -> InputReader | Ros2Reader | BagReader:
    kind, port = parse_input(spec)
    if kind == "rosbag2":
        from .rosbag import BagReader

        if rosbag is None:
            raise ValueError("--input rosbag2 needs its settings (cp_agent.real.rosbag.from_args)")
        return BagReader(handler, log, rosbag)
    if kind == "stdin":
        return StdinReader(handler, log, stream)
    if kind == "udp":
        assert port is not None  # parse_input gives udp and tcp a port
        return UdpReader(handler, log, bind, port)
    if kind == "tcp":
        assert port is not None
        return TcpReader(handler, log, bind, port, max_clients=tcp_max_clients, idle_s=tcp_idle_s)
    if bus is None:
        raise ValueError(f"--input {kind} needs the bus")
    if kind == "ros2":
        from ..ros2.reader import Ros2Reader

        if ros2 is None:
            raise ValueError("--input ros2 needs its settings (cp_agent.ros2.reader.from_args)")
        return Ros2Reader(handler, log, bus, scenario, ros2, map_origin=origin)
    return ZenohReader(handler, log, bus, real_key(scenario, station_id))
