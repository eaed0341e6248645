"""Why 4 on an open bus: five invented stations *with* liveliness tokens (admission lets them
in) stand round a real car that reports its own position and claim free space. Against a real
cp-fusion --screening on a real router, the car stays occupied and the Sybils' evidence is
removed, and the report says so."""

from __future__ import annotations

import math
import threading
import time

from conftest import console
from helpers.hostile import Outputs, start_fusion

from cp_schemas import grids, keys, models
from cp_schemas.grids import spec_of_grid

CAR = (6.0, 4.0)
OBSERVER = (0.0, 0.0)
SYBILS = [900 + i for i in range(5)]


def _cpm(sid: int, seq: int, x: float, y: float, objects: list[tuple[float, float]]) -> models.CPM:
    """A standing vehicle at (x, y) with a 360-degree, 50 m sensor that sees ``objects``."""
    return models.CPM(
        header=models.Header(station_id=sid, generation_time_ns=time.time_ns(), seq=seq),
        originating_vehicle=models.OriginatingVehicle(x=x, y=y, x_std=0.3, y_std=0.3, yaw_std=0.02),
        sensors=[models.SensorInfo(fov_deg=360.0, range_m=50.0)],
        objects=[models.PerceivedObject(object_id=i, x=ox, y=oy) for i, (ox, oy) in enumerate(objects)],
    )


def test_sybils_with_tokens_cannot_erase_a_reporting_car(router, bus, procs):
    scen = "sybilopen"
    fusion = start_fusion(procs, console, router, scen, "--admit", "alive", "--screening", "--max-age-ms", "2000")
    out = Outputs(bus, scen)
    tokens = [bus.declare_alive(scen, "agent", s) for s in (1, 2, *SYBILS)]
    stop, attack = threading.Event(), threading.Event()

    def publish() -> None:
        seq = 0
        while not stop.wait(0.05):
            seq += 1
            bus.publish(keys.cpm(scen, 1), _cpm(1, seq, *OBSERVER, [CAR]))  # sees the car
            bus.publish(keys.cpm(scen, 2), _cpm(2, seq, *CAR, [OBSERVER]))  # the car, seeing the observer
            if attack.is_set():
                for i, s in enumerate(SYBILS):  # round the car, seeing nothing: "all free"
                    a = 2 * math.pi * i / len(SYBILS)
                    bus.publish(keys.cpm(scen, s), _cpm(s, seq, CAR[0] + 3 * math.cos(a), CAR[1] + 3 * math.sin(a), []))

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    try:
        deadline = time.monotonic() + 20
        while not (out.report_msgs and {1, 2} <= set(out.report_msgs[-1].header.agents)):
            assert time.monotonic() < deadline, procs.output(fusion)[-2000:]
            out.poll()
            time.sleep(0.05)
        attack.set()
        t_attack = time.monotonic()
        out.collect(3.0)
    finally:
        stop.set()
        th.join()
        for t in tokens:
            t.undeclare()
    assert fusion.poll() is None, procs.output(fusion)
    late = [(t, g) for t, g in out.grid_msgs if t >= t_attack + 1.0]
    assert len(late) >= 10
    assert any(set(SYBILS) <= set(g.header.agents) for _, g in late), "the Sybils were never admitted"
    for _, g in late:  # the car is occupied in every grid from 1 s after the attack began
        prob = grids.array_from_grid(g.grid, "occupancy")
        r, c = spec_of_grid(g.grid).world_to_cell(*CAR)
        assert prob[int(r), int(c)] >= 0.7, prob[int(r), int(c)]
    last = {a.station_id: a for a in out.report_msgs[-1].agents}
    assert all(last[s].excluded and last[s].trust == 0.0 and last[s].screen_flags for s in SYBILS), last
    for s in (1, 2):
        assert not last[s].excluded and last[s].trust >= 0.9, last[s]
    assert "EXCLUDED" in last[SYBILS[0]].summary
