"""Benchmark: recorder throughput and replay timing accuracy.

    cp-bench mcap [--agents 100] [--hz 10] [--objects 30] [--grid-size 200]
                                        [--seconds 10] [--live] [--json]

1. Writer capacity: the recorder's per-message work (decode with the contract codec,
   raw write, foxglove.* conversions, zstd chunks, flush every 0.25 s) fed as fast as
   possible with a synthetic run: ``agents`` CPMs at ``hz`` with ``objects`` objects each,
   plus a fused grid and an uncertainty map at ``hz``. Reports messages/s and MB/s of bus
   payload, and how many times real time that is.
2. Live recording (``--live``): the same traffic published at its real rate through a
   loopback router to a ``cp-record`` process; reports what arrived in the file vs sent.
3. Replay timing: the log from (1) replayed through a loopback router with original
   timing; lateness = actual publish time - scheduled deadline (p50/p99/max).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from cp_schemas import codec, keys, models
from sim_bridge.mcap_io import reader, synth
from sim_bridge.mcap_io.replay import replay
from sim_bridge.mcap_io.writer import LogWriter

SCENARIO = "bench"


def make_traffic(agents: int, hz: float, objects: int, grid_size: int, seconds: float, t0: int):
    """[(key, payload, t_ns)] in time order: agent i sends at offset i/agents of the period."""
    period = int(1e9 / hz)
    steps = int(seconds * hz)
    out = []
    grid_cache: dict[int, tuple[models.FusedGrid, models.UncertaintyMap]] = {}
    for s in range(steps):
        base = t0 + s * period
        for a in range(agents):
            t = base + (a * period) // max(agents, 1)
            out.append((keys.cpm(SCENARIO, a + 1), codec.encode(synth.cpm(a + 1, s, t, n_objects=objects)), t))
        t = base + period // 2
        # Grids: a few distinct ones reused (generation is not what we measure).
        g = grid_cache.get(s % 4)
        if g is None:
            g = (synth.fused_grid(s, t, size=grid_size), synth.uncertainty_map(s, t, size=grid_size))
            grid_cache[s % 4] = g
        fg, um = g
        fg = fg.model_copy(update={"header": fg.header.model_copy(update={"generation_time_ns": t, "seq": s})})
        um = um.model_copy(update={"header": um.header.model_copy(update={"generation_time_ns": t, "seq": s})})
        out.append((keys.grid(SCENARIO), codec.encode(fg), t))
        out.append((keys.uncertainty(SCENARIO), codec.encode(um), t + 1))
    out.sort(key=lambda x: x[2])
    return out


def bench_writer(traffic, path: Path) -> dict:
    nbytes = sum(len(p) for _, p, _ in traffic)
    t = time.perf_counter()
    c = time.process_time()
    with LogWriter(path) as w:
        for key, payload, t_ns in traffic:
            w.record(key, payload, t_ns)
    dt = time.perf_counter() - t
    cpu = time.process_time() - c
    span = (traffic[-1][2] - traffic[0][2]) / 1e9
    return {
        "messages": len(traffic),
        "payload_MB": nbytes / 1e6,
        "seconds": dt,
        "msgs_per_s": len(traffic) / dt,
        "MB_per_s": nbytes / 1e6 / dt,
        "x_realtime": span / dt if dt else 0.0,
        "cpu_s": cpu,
        "msgs_per_cpu_s": len(traffic) / cpu if cpu else 0.0,
        "MB_per_cpu_s": nbytes / 1e6 / cpu if cpu else 0.0,
        "file_MB": path.stat().st_size / 1e6,
        "visual_messages": w.stats.visual,
    }


def bench_live(traffic, tmp: Path, endpoint: str) -> dict:
    from cp_schemas.bus import Bus, BusConfig
    from sim_bridge.processes import Proc, bus_args

    out = tmp / "live.mcap"
    rec = Proc(
        [
            sys.executable,
            "-m",
            "sim_bridge.record_cli",
            "--out",
            str(out),
            "--keys",
            f"cp/{SCENARIO}/**",
            "--status-every",
            "0",
            *bus_args(endpoint),
        ]
    )
    if not rec.wait_for("recording", 30):
        raise RuntimeError(rec.stderr)
    time.sleep(1.5)
    with Bus(BusConfig(mode="client", connect=[endpoint])) as bus:
        st = replay_list(traffic, lambda k, p: bus.publish(k, p, large=True))
        time.sleep(1.0)
    rec.stop(60)
    li = reader.info(out)
    got = sum(c.count for c in li.channels.values() if c.kind == "raw")
    lost_by_kind: dict[str, int] = {}
    for key, _, _ in traffic:
        kind = key.split("/")[2]
        lost_by_kind[kind] = lost_by_kind.get(kind, 0) + 1
    for c in li.channels.values():
        if c.kind == "raw":
            lost_by_kind[c.topic.split("/")[2]] -= c.count
    dropped_queue = li.metadata.get("cp_hybrid.recording.end", {}).get("dropped_queue_full", "?")
    return {
        "sent": len(traffic),
        "recorded": got,
        "lost_by_kind": lost_by_kind,
        "recorder_queue_drops": dropped_queue,
        "loss_pct": 100.0 * (len(traffic) - got) / len(traffic),
        "publisher_p99_late_ms": st,
        "recorder_exit": rec.p.returncode,
    }


def replay_list(traffic, publish) -> float:
    """Publish an in-memory list on its schedule; returns p99 lateness in ms."""
    import numpy as np

    base_log = traffic[0][2]
    base = time.monotonic()
    late = []
    for key, payload, t_ns in traffic:
        deadline = base + (t_ns - base_log) / 1e9
        rem = deadline - time.monotonic()
        if rem > 0.0003:
            time.sleep(rem - 0.0002)
        while time.monotonic() < deadline:
            pass
        late.append(time.monotonic() - deadline)
        publish(key, payload)
    return float(np.percentile(np.asarray(late) * 1e3, 99))


def bench_replay(path: Path, endpoint: str, speed: float) -> dict:
    from cp_schemas.bus import Bus, BusConfig

    with Bus(BusConfig(mode="client", connect=[endpoint])) as bus:
        time.sleep(0.5)

        def publish(key: str, payload: bytes, attachment: bytes | None) -> None:
            bus.publish(key, payload, large=True, attachment=attachment)

        st = replay(str(path), publish, speed=speed)
    lat = st.lateness_ms()
    return {
        "speed": speed,
        "published": st.published,
        "wall_s": st.wall_s,
        "log_span_s": st.log_span_s,
        "lateness_ms": lat,
    }


def run(
    agents: int = 100,
    hz: float = 10.0,
    objects: int = 30,
    grid_size: int = 200,
    seconds: float = 10.0,
    live: bool = False,
    speeds=(1.0,),
) -> dict:
    from sim_bridge.processes import start_router

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        t0 = time.time_ns()
        t = time.perf_counter()
        traffic = make_traffic(agents, hz, objects, grid_size, seconds, t0)
        gen_s = time.perf_counter() - t
        cpm_bytes = [len(p) for k, p, _ in traffic if "/cpm/" in k]
        grid_bytes = [len(p) for k, p, _ in traffic if "/grid/" in k]
        result: dict[str, Any] = {
            "config": {"agents": agents, "hz": hz, "objects": objects, "grid_size": grid_size, "seconds": seconds},
            "traffic": {
                "messages": len(traffic),
                "cpm_bytes_avg": sum(cpm_bytes) / len(cpm_bytes),
                "grid_bytes": grid_bytes[0] if grid_bytes else 0,
                "offered_msgs_per_s": len(traffic) / seconds,
                "offered_MB_per_s": sum(len(p) for _, p, _ in traffic) / 1e6 / seconds,
                "generation_s": gen_s,
            },
        }
        log_path = tmp / "bench.mcap"
        result["writer"] = bench_writer(traffic, log_path)
        router, endpoint = start_router()
        try:
            result["replay"] = [bench_replay(log_path, endpoint, s) for s in speeds]
            if live:
                result["live"] = bench_live(traffic, tmp, endpoint)
        finally:
            router.stop()
    return result


def format_result(r: dict) -> str:
    c, tr, w = r["config"], r["traffic"], r["writer"]
    lines = [
        f"traffic: {c['agents']} agents x {c['hz']:g} Hz CPMs ({c['objects']} objects, {tr['cpm_bytes_avg']:.0f} B avg) "
        f"+ grid {c['grid_size']}x{c['grid_size']} ({tr['grid_bytes']} B) + uncertainty map at {c['hz']:g} Hz, "
        f"{c['seconds']:g} s = {tr['messages']} messages, offered {tr['offered_msgs_per_s']:.0f} msg/s, "
        f"{tr['offered_MB_per_s']:.2f} MB/s",
        f"writer:  {w['msgs_per_s']:.0f} msg/s, {w['MB_per_s']:.1f} MB/s of payload ({w['x_realtime']:.1f}x real time; "
        f"per CPU second {w['msgs_per_cpu_s']:.0f} msg, {w['MB_per_cpu_s']:.1f} MB); "
        f"file {w['file_MB']:.1f} MB for {w['messages']} raw + {w['visual_messages']} visual messages",
    ]
    for rp in r.get("replay", []):
        lat = rp["lateness_ms"]
        lines.append(
            f"replay x{rp['speed']:g}: {rp['published']} msgs over {rp['wall_s']:.2f} s (log span "
            f"{rp['log_span_s']:.2f} s); lateness p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms, "
            f"max {lat['max']:.3f} ms"
        )
    if "live" in r:
        lv = r["live"]
        lines.append(
            f"live:    sent {lv['sent']}, recorded {lv['recorded']} ({lv['loss_pct']:.2f}% lost) through a "
            f"loopback router into cp-record; lost by kind {lv['lost_by_kind']}"
        )
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--agents", type=int, default=100)
    p.add_argument("--hz", type=float, default=10.0)
    p.add_argument("--objects", type=int, default=30)
    p.add_argument("--grid-size", type=int, default=200, help="grid cells per side")
    p.add_argument("--seconds", type=float, default=10.0, help="simulated traffic duration")
    p.add_argument("--speed", type=float, action="append", default=None, help="replay speed(s) (default 1)")
    p.add_argument("--live", action="store_true", help="also record live through a router into cp-record")
    p.add_argument("--json", action="store_true")


def run_from_args(args: argparse.Namespace) -> int:
    r = run(args.agents, args.hz, args.objects, args.grid_size, args.seconds, args.live, tuple(args.speed or [1.0]))
    print(json.dumps(r, indent=2) if args.json else format_result(r))
    return 0


def register(subparsers) -> None:
    """Hook for ``cp-bench``'s subcommand registry: ``cp-bench mcap``."""
    p = subparsers.add_parser("mcap", help="MCAP recorder throughput and replay timing")
    add_arguments(p)
    p.set_defaults(func=run_from_args)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="cp-bench mcap",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)
    return run_from_args(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
