"""A real vehicle as a cp-agent source: records from stdin, UDP, TCP or the Zenoh bus.

    cp-agent --station-id 42 --source real --input udp:5600 --origin 48.137,11.575

Every record passes the same checks (``cp_agent.real.intake``); good ones become views that
cp-agent turns into CPMs with its usual rate, delay, jitter and loss. Views are kept in order
(not latest-wins), so the CPMs are the same whichever path the records took.
"""

from __future__ import annotations

import argparse
import queue
import threading

from cp_schemas import models
from cp_schemas.errors import ConfigurationError, Unavailable

from ..real import settings as real_settings
from ..real.inputs import InputReader, make_reader, parse_input
from ..real.intake import ClockWatch, Intake, StampWindow
from ..real.rosbag import BagReader
from ..ros2.reader import Ros2Reader
from . import SourceContext


class RealSource:
    name = "real"

    @staticmethod
    def add_arguments(g: argparse._ArgumentGroup) -> None:
        from ..real import rosbag
        from ..ros2 import reader as ros2_reader

        real_settings.add_arguments(g)
        ros2_reader.add_arguments(g)
        rosbag.add_arguments(g)

    def __init__(self, source_args: list[str], args: argparse.Namespace) -> None:
        if source_args:
            raise ConfigurationError("--source real takes no argument; choose the path with --input")
        if not args.input:
            raise ConfigurationError(
                "--source real needs --input stdin | udp:PORT | tcp:PORT | zenoh | ros2 | rosbag2:PATH"
            )
        try:
            parse_input(args.input)
        except ValueError as e:
            raise ConfigurationError(str(e)) from None
        self.spec = args.input
        self.bind = args.bind
        self.settings = real_settings.from_args(args)
        self.ros2 = None
        if parse_input(args.input)[0] == "ros2":
            from ..ros2 import reader as ros2_reader

            self.ros2 = ros2_reader.from_args(args)
        self.rosbag = None
        if parse_input(args.input)[0] == "rosbag2":
            from ..real import rosbag

            self.rosbag = rosbag.from_args(args)  # opens the bag and checks its topics now
            if self.rosbag.stamps == "recorded" and self.settings.window.max_age_ms > 0:
                self.settings.window = StampWindow(self.settings.window.max_future_ms, 0.0)  # past stamps by design
        self._q: queue.Queue[models.AgentView] = queue.Queue(maxsize=1000)
        self.overflow = 0
        self._lock = threading.Lock()
        self.reader: InputReader | Ros2Reader | BagReader | None = None
        self._closing = threading.Event()

    def start(self, ctx: SourceContext) -> None:
        s = self.settings
        self.intake = Intake(
            ctx.station_id,
            s.origin,
            ctx.log,
            gate=s.gate,
            sensors=s.sensors,
            stall_s=s.stall_s,
            max_skew_ms=s.max_skew_ms,
            window=s.window,
            clock=ClockWatch(ctx.bus, ctx.scenario),
        )
        try:
            reader = make_reader(
                self.spec,
                self._handle,
                ctx.log,
                bind=self.bind,
                bus=ctx.bus,
                scenario=ctx.scenario,
                station_id=ctx.station_id,
                ros2=self.ros2,
                rosbag=self.rosbag,
                origin=s.origin,
                tcp_max_clients=s.tcp_max_clients,
                tcp_idle_s=s.tcp_idle_s,
            )
        except OSError as e:
            raise Unavailable(f"cannot open --input {self.spec} on {self.bind}: {e}") from None
        self.reader = reader
        self._log = ctx.log
        reader.start()
        ctx.log.info(
            "real vehicle input: %s, origin %s",
            reader.describe,
            f"{s.origin.lat},{s.origin.lon},{s.origin.alt}" if s.origin else "none (local frame only)",
        )

    def _handle(self, payload: bytes, where: str, kind: str) -> None:
        with self._lock:  # one intake state (gate, stamp order) whatever thread the data came on
            if kind == "too_long":
                self.intake.touch()
                self.intake.reject("too_long", "line longer than 256 KiB, skipped", where)
                return
            if kind not in ("record", "cpm"):  # a reader's own refusal (ros2 bad_cdr, tcp_refused, ...)
                if not kind.startswith("tcp_"):  # connection events are no feed input: no touch
                    self.intake.touch()
                self.intake.reject(kind, payload.decode(errors="replace") or kind, where)
                return
            view = self.intake.accept_cpm(payload, where) if kind == "cpm" else self.intake.accept(payload, where)
        if view is None:
            return
        if self.reader is not None and self.reader.kind in ("stdin", "tcp", "rosbag2"):
            # streams and files: back-pressure (the pipe, socket or bag waits), nothing is dropped
            while not self._closing.is_set():
                try:
                    self._q.put(view, timeout=0.2)
                    return
                except queue.Full:
                    continue
            return
        while True:  # datagrams and bus samples: newest wins when the agent falls behind
            try:
                self._q.put_nowait(view)
                return
            except queue.Full:
                try:
                    self._q.get_nowait()
                    self.overflow += 1
                except queue.Empty:
                    pass

    def next_view(self, timeout: float) -> models.AgentView | None:
        self.intake.check_stall()
        try:
            return self._q.get(timeout=timeout)
        except queue.Empty:
            return None

    @property
    def finished(self) -> bool:
        return bool(self.reader is not None and self.reader.eof and self._q.empty())

    def status(self) -> str:
        s = self.intake.status()
        return s + (f" queue_overflow={self.overflow}" if self.overflow else "")

    def close(self) -> None:
        self._closing.set()
        if self.reader is not None:
            self.reader.close()
            self._log.info("final: %s", self.status())  # a short feed ends before any periodic line
