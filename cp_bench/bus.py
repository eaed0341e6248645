"""Bus benchmark: codec throughput per core and end-to-end latency through a router.

    cp-bench bus [--quick]

Prints (1) CPM encode + validate + decode throughput on one core for a 30-object CPM and
(2) latency from an agent's put to the subscriber's callback, through a cp-router on
loopback, for 1, 10 and 100 agents at 10 Hz with 30 objects per CPM. The agents are
separate Zenoh sessions (client mode) in one publisher process; the router and the
subscriber are processes of their own, as in a deployment.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import subprocess
import sys
import time

import numpy as np

from cp_schemas import codec, keys, models
from cp_schemas.bus import Bus, BusConfig


def sample_cpm(station_id: int, seq: int, n_objects: int = 30) -> models.CPM:
    return models.CPM(
        header=models.Header(station_id=station_id, generation_time_ns=time.time_ns(), seq=seq),
        originating_vehicle=models.OriginatingVehicle(x=1.0, y=2.0, vx=8.0, yaw=0.1, x_std=0.3, y_std=0.3),
        objects=[
            models.PerceivedObject(
                object_id=i, x=10.0 + i, y=-5.0 + 0.3 * i, vx=4.0, vy=-1.0, yaw=0.2, existence_confidence=0.9
            )
            for i in range(n_objects)
        ],
    )


def codec_throughput(seconds: float = 2.0) -> dict[str, float]:
    msg = sample_cpm(1, 1)
    payload = codec.encode(msg)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(200):
            codec.decode(models.CPM, codec.encode(msg))
        n += 200
    dt = time.perf_counter() - t0
    return {"msgs_per_s": n / dt, "us_per_msg": dt / n * 1e6, "bytes": len(payload)}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _publisher(endpoint: str, n_agents: int, hz: float, seconds: float, n_objects: int, n_sessions: int = 0) -> None:
    """Runs in its own process: n_agents publishers, each putting at ``hz``, staggered, over
    ``n_sessions`` Zenoh sessions (0: one per agent, as separate agent processes would)."""
    n_sessions = n_sessions or n_agents
    buses = [Bus(BusConfig(mode="client", connect=[endpoint])) for _ in range(n_sessions)]
    pubs = [buses[i % n_sessions].publisher(keys.cpm("bench", i)) for i in range(n_agents)]
    templates = [sample_cpm(i, 0, n_objects) for i in range(n_agents)]
    time.sleep(1.0)
    period = 1.0 / hz
    t0 = time.monotonic() + 0.2
    ticks = int(seconds * hz)
    for k in range(ticks):
        for i in range(n_agents):
            due = t0 + k * period + i * period / n_agents
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            m = templates[i]
            m.header.seq = k
            m.header.generation_time_ns = time.time_ns()
            pubs[i].put(codec.encode(m))
    time.sleep(0.5)
    for b in buses:
        b.close()


WARMUP_S = 2.0
"""Messages of the first seconds are reported apart: right after 100 sessions open, their
routes are still settling and the first second's p50 is ~60 ms (measured), which is start-up,
not the steady state the latency target is about."""


def latency_case(
    n_agents: int,
    seconds: float,
    hz: float = 10.0,
    n_objects: int = 30,
    n_sessions: int = 0,
    warmup_s: float = WARMUP_S,
) -> dict[str, float]:
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    bindir = os.path.dirname(sys.executable)
    router = subprocess.Popen([os.path.join(bindir, "cp-router"), "--listen", endpoint, "--log-level", "WARNING"])
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.05)
        with Bus(BusConfig(mode="client", connect=[endpoint])) as bus:
            inbox = bus.subscribe("cp/bench/cpm/*", maxsize=1_000_000, decode=False)
            pub = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "cp_bench.bus",
                    "--publisher",
                    endpoint,
                    str(n_agents),
                    str(hz),
                    str(seconds + warmup_s),
                    str(n_objects),
                    str(n_sessions),
                ]
            )
            pub.wait(timeout=seconds + warmup_s + 120)
            time.sleep(0.3)
            got = inbox.drain(max_items=10_000_000)
        lat: list[float] = []
        warm: list[float] = []
        first_tick = int(round(warmup_s * hz))
        for r in got:
            m = codec.decode(models.CPM, r.payload)
            (lat if m.header.seq >= first_tick else warm).append((r.recv_ns - m.header.generation_time_ns) / 1e6)
        a = np.array(lat)
        expected = (int((seconds + warmup_s) * hz) - first_tick) * n_agents
        return {
            "agents": n_agents,
            "received": len(a),
            "expected": expected,
            "warmup_received": len(warm),
            "warmup_p50_ms": float(np.percentile(warm, 50)) if warm else math.nan,
            "warmup_p99_ms": float(np.percentile(warm, 99)) if warm else math.nan,
            "p50_ms": float(np.percentile(a, 50)) if len(a) else math.nan,
            "p99_ms": float(np.percentile(a, 99)) if len(a) else math.nan,
            "max_ms": float(a.max()) if len(a) else math.nan,
            "overflow": inbox.overflow,
        }
    finally:
        router.terminate()
        router.wait(timeout=10)


def strictness_cost(seconds: float = 1.0) -> dict[str, float]:
    """Decode of one 30-object CPM: the codec (strict mode + duplicate-key scan) against a plain
    lax ``model_validate_json`` of the same bytes, interleaved so both see the same load."""
    payload = codec.encode(sample_cpm(1, 1))
    t = {"codec": 0.0, "lax": 0.0}
    n, t_end = 0, time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        t0 = time.perf_counter()
        for _ in range(100):
            codec.decode(models.CPM, payload)
        t1 = time.perf_counter()
        for _ in range(100):
            models.CPM.model_validate_json(payload)
        t["codec"] += t1 - t0
        t["lax"] += time.perf_counter() - t1
        n += 100
    return {"codec_us": t["codec"] / n * 1e6, "lax_us": t["lax"] / n * 1e6, "ratio": t["codec"] / t["lax"]}


def run(args: argparse.Namespace) -> int:
    print("== cp-bench bus ==")
    c = codec_throughput(1.0 if args.quick else 3.0)
    print(
        f"codec: 30-object CPM ({c['bytes']:.0f} B JSON): encode+validate+decode "
        f"{c['msgs_per_s']:,.0f} msg/s per core ({c['us_per_msg']:.1f} us/msg)"
    )
    k = strictness_cost(0.5 if args.quick else 2.0)
    print(
        f"decode only: strict + duplicate-key scan {k['codec_us']:.1f} us, lax pydantic {k['lax_us']:.1f} us "
        f"(ratio {k['ratio']:.2f})"
    )
    print("\nend-to-end latency, agent put -> subscriber callback, via cp-router on loopback, 10 Hz, 30 objects")
    print(
        "(each agent its own Zenoh session, as separate processes would be; last row: the same 100 "
        "agents sharing one session, the baseline that isolates per-session cost)"
    )
    print(f"(steady state, after {WARMUP_S:g} s of warm-up; the warm-up's own p50/p99 in the last columns)")
    print(
        f"{'agents':>7} {'sessions':>9} {'received':>9} {'expected':>9} {'p50_ms':>8} {'p99_ms':>8} {'max_ms':>8}"
        f" {'warm_p50':>9} {'warm_p99':>9}"
    )
    for n, sessions in ((1, 1), (10, 10), (100, 100), (100, 1)):
        seconds = (3.0 if args.quick else 10.0) if n == 1 else (2.0 if args.quick else 5.0)
        r = latency_case(n, seconds, n_sessions=sessions)
        print(
            f"{r['agents']:>7} {sessions:>9} {r['received']:>9} {r['expected']:>9} {r['p50_ms']:>8.2f} "
            f"{r['p99_ms']:>8.2f} {r['max_ms']:>8.2f} {r['warmup_p50_ms']:>9.2f} {r['warmup_p99_ms']:>9.2f}",
            flush=True,
        )
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="shorter runs")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cp-bench bus", description=__doc__.split("\n\n")[0])
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--publisher":
        _publisher(
            sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6]), int(sys.argv[7])
        )
    else:
        raise SystemExit(main())
