"""cp-bench etsi: the ETSI UPER codec against the project's JSON, on a simulated run's CPMs.

    cp-bench etsi [--seconds 20] [--objects 30] [--asn1-dir DIR]

Prints (1) UPER encode+decode rate per CPM with N objects on one core, for the generated fast
codec and for asn1tools in the same command (their ratio), each for the bits alone (ETSI values
<-> bytes) and with the conversion both ways (project CPM -> bytes -> project CPM; for the fast
codec with the objects as columns and, for comparison, as value dicts), beside the JSON path's
rate; rates are per second of process CPU time, wall-clock rates in brackets;
(2) bytes per CPM, JSON vs UPER, over the shipped scenario's CPMs, (3) the share of those CPMs
within the 1398-byte GeoNetworking SDU, as one message and with ETSI segmentation.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from cp_schemas import codec, models
from sim_bridge.world import wire
from sim_bridge.world.sensors import SensorScene, VirtualSensor
from sim_bridge.world.sumo_world import SumoWorld, scenario_sumocfg


def simulated_cpms(
    seconds: float = 10.0, seed: int = 7, scenario: str = "roundabout", connected: str = "type:connected"
) -> list[models.CPM]:
    """One CPM per connected vehicle per 0.1 s step from a real SUMO run (in this process)."""
    world = SumoWorld(scenario_sumocfg(scenario), seed=seed, connected=connected)
    sensors: dict[int, VirtualSensor] = {}
    seqs: dict[int, int] = {}
    out: list[models.CPM] = []
    try:
        for _ in range(int(round(seconds / world.step_length))):
            v = world.step()
            scene = SensorScene(v)
            for i in world.connected_indices():
                sid = int(v["station_id"][i])
                s = sensors.setdefault(sid, VirtualSensor(sid, seed=seed))
                view = wire.agent_view(s.observe(scene, int(i), world.occluders, world.time_ns))
                seq = seqs.get(sid, 0)
                seqs[sid] = seq + 1
                out.append(
                    models.CPM(
                        header=models.Header(station_id=sid, generation_time_ns=view.time_ns, seq=seq),
                        originating_vehicle=view.ego,
                        sensors=view.sensors,
                        objects=view.objects,
                    )
                )
    finally:
        world.close()
    return out


def synthetic_cpm(n_objects: int, seed: int = 0) -> models.CPM:
    rng = np.random.default_rng(seed)
    objs = [
        models.PerceivedObject(
            object_id=i,
            x=float(rng.uniform(-60, 60)),
            y=float(rng.uniform(-60, 60)),
            vx=float(rng.normal(0, 8)),
            vy=float(rng.normal(0, 8)),
            yaw=float(rng.uniform(-math.pi, math.pi)),
            x_std=0.2,
            y_std=0.2,
            existence_confidence=0.9,
        )
        for i in range(n_objects)
    ]
    return models.CPM(
        header=models.Header(station_id=1, generation_time_ns=5_000_000_000, seq=0),
        originating_vehicle=models.OriginatingVehicle(x=3.0, y=-4.0, yaw=0.7, vx=8.0, x_std=0.3, y_std=0.3),
        sensors=[models.SensorInfo(fov_deg=120.0, range_m=60.0)],
        objects=objs,
    )


def _rate(fn, min_s: float) -> tuple[float, float]:
    """Calls per second of process CPU time, and per second of wall time."""
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.process_time() - c0 < min_s:
        fn()
        n += 1
    return n / (time.process_time() - c0), n / (time.perf_counter() - t0)


def _rates(etsi, cpm: models.CPM, min_s: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """(bits only: ETSI values -> bytes -> ETSI values, with conversion: CPM -> bytes -> CPM)."""
    d = etsi.decode(etsi.encode(cpm))
    items = sorted(d.containers.items())
    bits = _rate(lambda: etsi.decode(etsi.pack(d.station_id, d.management, items)), min_s)
    full = _rate(lambda: etsi.to_cpm(etsi.decode(etsi.encode(cpm)), seq=0), min_s)
    return bits, full


def _fmt(r: tuple[float, float]) -> str:
    return f"{r[0]:7.0f}/s ({r[1]:6.0f}/s wall)"


def print_rates(spec, ctx, n_objects: int, min_s: float) -> None:
    from cp_schemas.etsi.codec import EtsiCodec

    fast, dicts, slow = EtsiCodec(spec, ctx), EtsiCodec(spec, ctx, columns=False), EtsiCodec(spec, ctx, fast=False)
    cpm = synthetic_cpm(n_objects)
    uper, js = fast.encode(cpm), codec.encode(cpm)
    # never print a rate for wrong bytes or objects
    assert uper == slow.encode(cpm) == dicts.encode(cpm), "fast codec, value dicts and asn1tools disagree"
    assert fast.to_cpm(fast.decode(uper), seq=0) == slow.to_cpm(slow.decode(uper), seq=0), "decodes disagree"
    f_bits, d_full = _rates(dicts, cpm, min_s)  # bits only: ETSI value dicts <-> bytes, no columns
    f_full = _rates(fast, cpm, min_s)[1]
    a_bits, a_full = _rates(slow, cpm, min_s)
    r_json = _rate(lambda: codec.decode(models.CPM, codec.encode(cpm)), min_s)
    print(f"codec, one core, CPM with {n_objects} objects ({len(uper)} B UPER, {len(js)} B JSON), per CPU second:")
    print("                     encode+decode (bits only)     + conversion both ways (CPM -> bytes -> CPM)")
    print(f"  UPER fast codec    {_fmt(f_bits)}        {_fmt(f_full)}  objects as columns")
    print(f"                                                   {_fmt(d_full)}  objects as value dicts")
    print(f"  UPER asn1tools     {_fmt(a_bits)}        {_fmt(a_full)}")
    print(f"  fast / asn1tools   {f_bits[0] / a_bits[0]:7.2f}x                      {f_full[0] / a_full[0]:7.2f}x")
    print(f"  columns / dicts                                    {f_full[0] / d_full[0]:7.2f}x")
    print(f"  JSON (pydantic)                                    {_fmt(r_json)}")
    print(f"  UPER fast / JSON   {f_full[0] / r_json[0]:7.2f} (with conversion)")
    print(f"  fast codec: {fast.stats.line()}")


def main(argv: list[str] | None = None) -> int:
    from cp_schemas.etsi import asn1
    from cp_schemas.etsi.codec import MAX_SDU, EtsiCodec
    from cp_schemas.etsi.convert import GeoContext
    from cp_schemas.geodesy import Origin

    p = argparse.ArgumentParser(prog="cp-bench etsi", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds of the shipped scenario")
    p.add_argument("--objects", type=int, default=30, help="objects per CPM for the rate figure")
    p.add_argument("--rate-seconds", type=float, default=2.0, help="CPU seconds per rate figure")
    p.add_argument("--asn1-dir", default=None, help=f"ETSI ASN.1 directory (default ${asn1.ENV})")
    p.add_argument("--seed", type=int, default=7)
    args = p.parse_args(argv)
    spec = asn1.load(args.asn1_dir)  # Asn1Missing: one line and exit 4 from cp-bench
    ctx = GeoContext(Origin(48.2656, 11.6707, 480.0), utc_offset_ns=1_797_163_200 * 10**9)
    print_rates(spec, ctx, args.objects, args.rate_seconds)
    c = EtsiCodec(spec, ctx)
    cpms = simulated_cpms(args.seconds, seed=args.seed)
    sizes = np.array([(len(codec.encode(m)), len(c.encode(m)), len(m.objects)) for m in cpms])
    seg = [c.encode_segments(m) for m in cpms]
    n_seg = np.array([len(s[0]) for s in seg])
    deferred = sum(len(s[1]) for s in seg)
    print(
        f"roundabout, {args.seconds:g} s, {len(cpms)} CPMs, objects per CPM mean {sizes[:, 2].mean():.1f} "
        f"max {sizes[:, 2].max()}:"
    )
    for name, col in (("JSON", 0), ("UPER", 1)):
        b = sizes[:, col]
        print(
            f"  {name}: bytes per CPM mean {b.mean():7.0f}  p50 {np.median(b):7.0f}  max {b.max():7d}  "
            f"within {MAX_SDU} B: {100.0 * (b <= MAX_SDU).mean():5.1f} %"
        )
    print(
        f"  UPER/JSON bytes {sizes[:, 1].sum() / sizes[:, 0].sum():.3f}; with segmentation: "
        f"{100.0 * np.mean(n_seg >= 1):.1f} % sent, {int((n_seg > 1).sum())} CPMs segmented, "
        f"{deferred} objects deferred"
    )
    print("crowded CPMs (synthetic objects 60 m around the sender):")
    for n in (30, 49, 60, 120, 255):
        m = synthetic_cpm(n, seed=n)
        parts, left = c.encode_segments(m)
        print(
            f"  {n:3d} objects: one message {len(c.encode(m)):5d} B -> {len(parts)} segment(s) "
            f"max {max(len(x) for x in parts)} B, {len(left)} deferred"
        )
    print(f"fast codec over these CPMs: {c.stats.line()}")
    load = os.getloadavg()
    print(f"process CPU {time.process_time():.1f} s; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    return 0
