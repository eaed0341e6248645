"""Real vehicle: message age and clock-skew readout; the fused grid back to the vehicle."""

from __future__ import annotations

import logging
import sys
import threading
import time

from conftest import ROOT
from helpers import samples

from cp_agent.real import RealVehicleAdapter
from cp_schemas import keys, models
from cp_schemas.bus import BusConfig


def test_age_and_clock_skew_readout_and_warning(bus, router, caplog):
    scen = "realskew"
    stop = threading.Event()
    sim_lag_ns = [0]

    def clock():  # a realtime simulation clock on UTC, optionally running behind
        step = 0
        while not stop.is_set():
            now = time.time_ns()
            bus.publish(
                keys.clock(scen),
                models.Clock(
                    time_ns=now - sim_lag_ns[0], wall_time_ns=now, step=step, step_length_s=0.1, pace="realtime"
                ),
            )
            step += 1
            time.sleep(0.05)

    th = threading.Thread(target=clock, daemon=True)
    th.start()
    log = logging.getLogger("test-real-skew")
    caplog.set_level(logging.INFO, logger="test-real-skew")
    try:
        with RealVehicleAdapter(
            BusConfig(mode="client", connect=[router]), 120, scenario=scen, log=log, max_skew_ms=200.0
        ) as car:
            time.sleep(0.8)
            ego = {"x": 1.0, "y": 2.0, "yaw": 0.0, "speed": 0.0}
            for _ in range(10):  # stamps 30 ms old: in sync
                car.publish(ego, stamp=time.time_ns() - 30_000_000)
                time.sleep(0.02)
            st = car.status()
            assert "skew_ms p50=-" in st and "age_ms p50=3" in st, st
            assert "clock skew" not in caplog.text
            sim_lag_ns[0] = 600_000_000  # the simulation falls 600 ms behind the vehicle's clock
            time.sleep(0.3)
            for _ in range(5):
                car.publish(ego, stamp=time.time_ns())
                time.sleep(0.02)
            assert "clock skew: the vehicle's stamps are +6" in caplog.text, caplog.text
            assert caplog.text.count("clock skew:") == 1  # warned once per excursion
            sim_lag_ns[0] = 0
            time.sleep(0.3)
            car.publish(ego, stamp=time.time_ns())
            assert "clock skew back within" in caplog.text
            k = car.intake.skew_ms.p50_max()
            assert k is not None and 550 < k[1] < 700, k
    finally:
        stop.set()
        th.join()


def test_subscriber_example_prints_occupancy_near_the_vehicle(bus, router, procs):
    scen = "realgrid"
    p = procs.start(
        sys.executable,
        str(ROOT / "examples" / "real_vehicle_subscriber.py"),
        "--scenario",
        scen,
        "--at=-40,-40",
        "--radius",
        "5",
        "--count",
        "2",
        "--mode",
        "client",
        "--connect",
        router,
        name="sub",
    )
    deadline = time.monotonic() + 15
    while "waiting for grids" not in procs.output(p) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    for _ in range(20):
        bus.publish(keys.grid(scen), samples.fused_grid())
        if p.poll() is not None:
            break
        time.sleep(0.2)
    assert p.wait(timeout=10) == 0, procs.output(p)
    out = procs.output(p)
    assert "vehicle=(-40.0, -40.0) within 5 m:" in out and "max p=" in out and "o" in out, out
