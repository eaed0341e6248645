"""Building blocks for hostile-input tests: a live cp-fusion, an honest agent publishing from
the test process (with its liveliness token), and collectors of what fusion publishes."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

from cp_schemas import keys, models
from cp_schemas.bus import Bus
from helpers import samples

FUSION_FLAGS = [
    "--grid-size",
    "100",
    "--resolution",
    "0.5",
    "--period-ms",
    "100",
    "--max-age-ms",
    "500",
    "--status-every",
    "1",
]


def start_fusion(procs, console, router: str, scenario: str, *extra: str):
    """A real cp-fusion process on the router (wall clock: no simulator)."""
    return procs.start(
        console("cp-fusion"),
        "--scenario",
        scenario,
        "--connect",
        router,
        "--mode",
        "client",
        *FUSION_FLAGS,
        *extra,
        name="fusion",
    )


def cpm_at(
    sid: int, seq: int, t_ns: int, objects: list[tuple[float, float]] | None = None, n_objects: int = 3
) -> models.CPM:
    """A valid CPM of station ``sid``, parked at the sample's position; ``objects`` replaces the
    sample's objects (x, y). Parked: a station sent at one position again and again with the
    sample's 8 m/s breaks physics, which screening (when on) rightly flags ('jump')."""
    c = samples.cpm(station_id=sid, seq=seq, t_ns=t_ns, n_objects=n_objects)
    c.originating_vehicle = c.originating_vehicle.model_copy(update={"vx": 0.0, "vy": 0.0, "yaw_rate": 0.0})
    if objects is not None:
        c.objects = [models.PerceivedObject(object_id=i, x=x, y=y) for i, (x, y) in enumerate(objects)]
    return c


@dataclass
class HonestAgent:
    """Station ``sid``: a liveliness token and one CPM every ``period_s``, stamped now."""

    bus: Bus
    scenario: str
    sid: int
    period_s: float = 0.05
    sent: list[int] = field(default_factory=list)  # seqs

    def __post_init__(self) -> None:
        self._stop = threading.Event()
        self._token = self.bus.declare_alive(self.scenario, "agent", self.sid)
        self._th = threading.Thread(target=self._run, daemon=True)

    def start(self) -> HonestAgent:
        self._th.start()
        return self

    def _run(self) -> None:
        seq = 0
        import zenoh

        key = keys.cpm(self.scenario, self.sid)
        pub = self.bus.session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
            express=True,
        )
        while not self._stop.wait(self.period_s):
            seq += 1
            pub.put(cpm_at(self.sid, seq, time.time_ns()).model_dump_json().encode())
            self.sent.append(seq)

    def stop(self) -> None:
        self._stop.set()
        self._th.join(timeout=2)


class Outputs:
    """Everything cp-fusion publishes for region ``main``, decoded."""

    def __init__(self, bus: Bus, scenario: str) -> None:
        self.grids = bus.subscribe(keys.grid(scenario, "main"), maxsize=100000)
        self.reports = bus.subscribe(keys.reliability(scenario, "main"), maxsize=100000)
        # (monotonic at arrival, grid): arrival is the bus thread's stamp, not the time this
        # thread drained it, so a test thread descheduled on a loaded machine shows no gap
        self.grid_msgs: list[tuple[float, models.FusedGrid]] = []
        self.report_msgs: list[models.ReliabilityReport] = []

    def poll(self) -> None:
        wall_to_mono = time.monotonic() - time.time_ns() / 1e9
        for r in self.grids.drain():
            if r.ok:
                self.grid_msgs.append((r.recv_ns / 1e9 + wall_to_mono, r.msg))
        self.report_msgs += [r.msg for r in self.reports.drain() if r.ok]

    def wait_grids(self, n: int, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.poll()
            if len(self.grid_msgs) >= n:
                return
            time.sleep(0.05)
        raise AssertionError(f"only {len(self.grid_msgs)} grids after {timeout} s")

    def wait_report(self, ok, failure: str, timeout: float = 20.0) -> None:
        """Until ``ok(report)`` holds for fusion's latest reliability report."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.poll()
            if self.report_msgs and ok(self.report_msgs[-1]):
                return
            time.sleep(0.05)
        raise AssertionError(failure)

    def wait_alive(self, sid: int, timeout: float = 20.0) -> None:
        """Until fusion's reports list ``sid`` among the stations with a liveliness token (a CPM
        sent before the token reached fusion would be refused, rightly)."""
        self.wait_report(
            lambda r: sid in r.inputs.agents_alive, f"fusion never saw station {sid}'s liveliness token", timeout
        )

    def grids_between(self, t0: float, t1: float) -> list[models.FusedGrid]:
        return [g for t, g in self.grid_msgs if t0 <= t <= t1]

    def collect(self, seconds: float) -> tuple[float, float]:
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            self.poll()
            time.sleep(0.05)
        return t0, time.monotonic()

    def settled_health(self, total=None, timeout: float = 20.0) -> models.InputHealth:
        """The counters once fusion has worked off its queue: ``total(health)`` (default:
        received + dropped) unchanged over 5 fresh reports in a row."""
        total = total or (lambda h: h.received + sum(h.dropped.values()))
        deadline = time.monotonic() + timeout
        self.poll()
        start = len(self.report_msgs)
        while time.monotonic() < deadline:
            self.poll()
            tail = [total(r.inputs) for r in self.report_msgs[start:][-5:]]
            if len(tail) == 5 and len(set(tail)) == 1:
                return self.report_msgs[-1].inputs
            time.sleep(0.1)
        raise AssertionError("fusion's input counters never settled")

    def last_health(self) -> models.InputHealth:
        self.poll()
        assert self.report_msgs, "no reliability report"
        return self.report_msgs[-1].inputs


def max_gap_s(stamps: list[float]) -> float:
    return max((b - a for a, b in zip(stamps, stamps[1:])), default=float("inf"))


ARRIVAL_GAP_S = 2.5
"""Longest pause allowed between grids *arriving* at the test under a flood: the way from fusion
runs through the router that is forwarding the flood, on the same 2 cores (a loaded CI host
showed 1.02 s there while fusion's own gaps stayed at 0.16 s)."""


def made_gap_s(grids: list[tuple[float, models.FusedGrid]]) -> float:
    """The longest pause between grids as fusion made them (their stamps): fusion's own cadence."""
    return max_gap_s(sorted(g.header.generation_time_ns / 1e9 for _, g in grids))


def grid_gaps(grids: list[tuple[float, models.FusedGrid]]) -> str:
    """The longest pause between grids as fusion stamped them and as they arrived here: a
    failure says whether fusion paused or the way to this process did."""
    arrived = max_gap_s([t for t, _ in grids])
    return f"longest gap: {made_gap_s(grids):.3f} s between grids made, {arrived:.3f} s between arrivals"


def assert_grids_flow(grids: list[tuple[float, models.FusedGrid]]) -> None:
    """Fusion never paused a second (its stamps), and the grids kept reaching this process."""
    assert made_gap_s(grids) < 1.0, grid_gaps(grids)
    assert max_gap_s([t for t, _ in grids]) < ARRIVAL_GAP_S, grid_gaps(grids)
