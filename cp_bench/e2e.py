"""``cp-bench e2e``: virtual agents -> router -> fusion shards, the latency users feel.

    cp-bench e2e [--agents 10 100 500] [--shards 1 2 4] [--seconds 10] [--map-m 400]

Per case: a ``cp-router`` on loopback; ``N`` virtual agents at 10 Hz (moving on small circles
over a square map, 10 parked cars each in their CPMs, 360° 50 m sensors), spread over two
publisher processes with one Zenoh session each; ``S`` ``cp-fusion`` processes, each owning
one tile of the map (``--tile``, 2 = halves, 4 = quadrants, grown by the 50 m sensor range + 2 m);
this process observes the grids. After a warm-up (reported apart) it measures:

* **grids per second per shard** that name at least one CPM, and (in brackets) those that name
  none (every agent stale or not yet admitted: no age to give);
* **age of the newest CPM in each published grid**: the grid's receive time here minus the
  newest ``generation_time_ns`` among the CPMs it names (``header.inputs``), p50/p99 over
  every grid of every shard; and the same for the **oldest** CPM a grid used;
* **grid publish jitter**: per shard, |interval between grids - period|, p99 and max;
* **bytes/s on the wire**: CPMs published, CPMs delivered to shards (the router sends one
  copy per interested shard), grids + uncertainty maps + reports published;
* **CPU per process** (user + system, % of one core, from /proc), every process of the case;
* **dropped messages**: per shard, the CPMs sent on the zone keys it subscribes to minus the
  CPMs it took in (its report's ``inputs.received``, read until it has caught up), the
  shards' rejected counts, and the agent-steps they left out as stale (older than
  ``--max-age-ms``) during the measured seconds.

Agents publish on zone-routed keys (``cp-agent --zone-m 50``), the shards subscribe only to the
zones near their tile (``cp-fusion --zone-m 50``): each CPM goes to the shards that need it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from cp_fusion_server.view_workers import process_cpu_s
from cp_schemas import codec, keys, models
from cp_schemas.bus import Bus, BusConfig
from cp_schemas.errors import Unavailable
from cp_schemas.geometry import tiles

from .e2e_agents import SCENARIO, ZONE_M, publisher_split
from .e2e_capacity import OVERLAP_M, shard_tiles
from .e2e_figures import SATURATED, CaseResult, GridSeen, dropped, print_capacity, print_row, summarize

BINDIR = Path(sys.executable).parent


# --- one case ---------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (and its threads) and of its running children
    (a shard's view workers)."""
    own = process_cpu_s(pid)
    if math.isnan(own):
        return own
    try:
        children = [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except (OSError, ValueError):
        children = []
    return own + sum(c for c in map(_cpu_s, children) if not math.isnan(c))


@dataclass
class _Processes:
    """The child processes of one case, each with its stderr in ``log_dir/<name>.log``."""

    log_dir: Path
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    def start(self, name: str, *cmd: str, stdout: int = subprocess.DEVNULL) -> subprocess.Popen:
        with open(self.log_dir / f"{name}.log", "w") as err:  # the child keeps its own copy of the fd
            self.procs[name] = subprocess.Popen(list(cmd), stdout=stdout, stderr=err, text=True)
        return self.procs[name]

    def stop_all(self) -> None:
        """Terminate in reverse start order (publishers first, the router last); kill stragglers."""
        for p in reversed(list(self.procs.values())):
            if p.poll() is None:
                p.terminate()
        for p in self.procs.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()


def _start_shards(
    procs: _Processes, bus_flags: list[str], extent: tiles.Tile, n_shards: int, resolution: float, workers: int
) -> None:
    """One ``cp-fusion`` per tile, on wall-clock time, subscribed to the zones near its tile,
    each with ``workers`` view workers."""
    for k, tile in enumerate(shard_tiles(extent, n_shards)):
        procs.start(
            f"fusion{k}",
            str(BINDIR / "cp-fusion"),
            *bus_flags,
            "--region",
            f"shard{k}",
            "--tile",
            ",".join(f"{v:g}" for v in tile),
            "--overlap-m",
            f"{OVERLAP_M:g}",
            "--zone-m",
            f"{ZONE_M:g}",
            "--resolution",
            f"{resolution:g}",
            "--clock",
            "wall",
            "--status-every",
            "1000",
            "--workers",
            str(workers),
        )


def _start_publishers(
    procs: _Processes, endpoint: str, n_agents: int, hz: float, total_s: float, extent: tiles.Tile, seed: int
) -> None:
    """The agents, split over two publisher processes (one Zenoh session each)."""
    for k, (first, n) in enumerate(publisher_split(n_agents)):
        if n:
            procs.start(
                f"agents{k}",
                sys.executable,
                "-m",
                "cp_bench.e2e_agents",
                endpoint,
                str(first),
                str(n),
                str(hz),
                str(total_s),
                json.dumps(extent),
                str(seed),
                stdout=subprocess.PIPE,
            )


def _measure(procs: _Processes, res: CaseResult, inboxes: list, warmup_s: float, total_s: float) -> int:
    """Wait out the sessions' opening and the warm-up, discard what arrived in it, then measure
    until the publishers are done: CPU per process over the window. Returns the window's end (UTC ns)."""
    t_start = time.monotonic()
    time.sleep(1.2 + warmup_s)  # sessions open (1 s), then the warm-up
    cpu0 = {name: _cpu_s(p.pid) for name, p in procs.procs.items()}
    t_measure, wall_measure = time.monotonic(), time.time_ns()
    for inbox in inboxes:
        inbox.drain(max_items=10_000_000)
    time.sleep(max(0.0, t_start + 1.2 + total_s - time.monotonic()))
    dt = time.monotonic() - t_measure
    res.cpu = {name: 100.0 * (_cpu_s(p.pid) - cpu0[name]) / dt for name, p in procs.procs.items()}
    res.seconds = dt
    return wall_measure + int(dt * 1e9)


def _count_expected(res: CaseResult, extent: tiles.Tile, n_shards: int) -> None:
    """Per shard, the CPMs sent on the zone keys it subscribes to."""
    for k, tile in enumerate(shard_tiles(extent, n_shards)):
        near = {keys.zone_chunk(z) for z in tiles.zones_near(tile, OVERLAP_M, ZONE_M)}
        res.expected[f"shard{k}"] = sum(c for z, c in res.zones.items() if z in near)


def run_case(
    n_agents: int,
    n_shards: int,
    seconds: float,
    warmup_s: float,
    map_m: float,
    resolution: float,
    hz: float = 10.0,
    seed: int = 1,
    log_dir: Path | None = None,
    workers: int = 0,
) -> CaseResult:
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    bus_flags = ["--mode", "client", "--connect", endpoint, "--scenario", SCENARIO, "--log-level", "WARNING"]
    extent = (0.0, 0.0, map_m, map_m)
    procs = _Processes(log_dir or Path(tempfile.mkdtemp(prefix="cp-bench-e2e-")))
    res = CaseResult(n_agents, n_shards, workers=workers)
    try:
        procs.start("router", str(BINDIR / "cp-router"), "--listen", endpoint, "--log-level", "WARNING")
        _wait_port(port)
        total_s = warmup_s + seconds
        res.publish_s = total_s
        _start_shards(procs, bus_flags, extent, n_shards, resolution, workers)
        with Bus(BusConfig(mode="client", connect=[endpoint])) as bus:
            grid_in = bus.subscribe(keys.all_of(SCENARIO, "grid"), maxsize=100000, decode=False)
            unc_in = bus.subscribe(keys.all_of(SCENARIO, "uncertainty"), maxsize=100000, decode=False)
            rel_in = bus.subscribe(keys.all_of(SCENARIO, "reliability"), maxsize=100000, decode=False)
            watch = bus.watch_alive(SCENARIO, role="fusion")
            deadline = time.monotonic() + 60
            while len(watch.alive_idents("fusion")) < n_shards and time.monotonic() < deadline:
                time.sleep(0.1)
            _start_publishers(procs, endpoint, n_agents, hz, total_s, extent, seed)
            until_ns = _measure(procs, res, [grid_in, unc_in, rel_in], warmup_s, total_s)
            _collect_publishers(procs.procs, res)
            _count_expected(res, extent, n_shards)
            _settle(rel_in, res, n_shards)
            _collect_grids(grid_in, res, until_ns, procs.log_dir)
            res.out_bytes += sum(len(r.payload) for r in unc_in.drain(max_items=10_000_000) if r.recv_ns < until_ns)
            _collect_reports(res, until_ns)
    finally:
        procs.stop_all()
    return res


def _collect_publishers(procs: dict[str, subprocess.Popen], res: CaseResult) -> None:
    """What the publisher processes sent (their last stdout line), per zone too."""
    for name, p in procs.items():
        if name.startswith("agents"):
            out, _ = p.communicate(timeout=120)
            got = json.loads(out.strip().splitlines()[-1])
            res.sent += got["sent"]
            res.cpm_bytes += got["bytes"]
            for z, c in got["zones"].items():
                res.zones[z] = res.zones.get(z, 0) + c


def _collect_grids(grid_in, res: CaseResult, until_ns: int, log_dir: Path) -> None:
    """Every grid received in the measured window: its size and the age of its CPMs."""
    for r in grid_in.drain(max_items=10_000_000):
        if r.recv_ns >= until_ns:
            continue
        try:
            g = codec.decode(models.FusedGrid, r.payload)
        except codec.Rejected as err:
            res.bad_grids += 1
            (log_dir / f"bad-grid-{res.bad_grids}.json").write_bytes(bytes(r.payload[:1_000_000]))
            print(f"cp-bench e2e: a grid on {r.key} did not decode ({err}); kept in {log_dir}", file=sys.stderr)
            continue
        res.out_bytes += len(r.payload)
        gens = [i.generation_time_ns for i in g.header.inputs]
        if not gens:  # every agent stale or not yet admitted: a grid, but no age to give
            res.empty_grids += 1
        else:
            res.grids.append(
                GridSeen(
                    g.header.region, r.recv_ns, (r.recv_ns - max(gens)) / 1e6, (r.recv_ns - min(gens)) / 1e6, len(gens)
                )
            )


def _collect_reports(res: CaseResult, until_ns: int) -> None:
    """Report bytes in the window, and the stale agent-steps and superseded CPMs each shard
    counted in it."""
    span: dict[str, list[tuple[int, int]]] = {}
    for r in res.reports:
        rep = codec.decode(models.ReliabilityReport, r.payload)
        if r.recv_ns < until_ns:
            res.out_bytes += len(r.payload)
            span.setdefault(rep.header.region, []).append((rep.inputs.stale, rep.inputs.superseded))
            res.stations.setdefault(rep.header.region, set()).update(rep.header.agents)
            if "total" in rep.timings_ms:
                res.step_ms.append(rep.timings_ms["total"])
    res.stale = {reg: max(s for s, _ in v) - min(s for s, _ in v) for reg, v in span.items()}
    res.superseded = {reg: max(n for _, n in v) - min(n for _, n in v) for reg, v in span.items()}


def _settle(rel_in, res: CaseResult, n_shards: int, timeout_s: float = 30.0) -> None:
    """Read the shards' reports until each has taken in every CPM it was sent (or its count
    stops growing for 3 s, or ``timeout_s``): a shard still busy is behind, not lossy."""
    last_change = time.monotonic()
    deadline = last_change + timeout_s
    while time.monotonic() < deadline:
        grew = False
        for r in rel_in.drain(max_items=10_000_000):
            res.reports.append(r)
            rep = codec.decode(models.ReliabilityReport, r.payload)
            reg = rep.header.region
            if rep.inputs.received > res.received.get(reg, -1):
                res.received[reg] = rep.inputs.received
                grew = True
            res.rejected[reg] = sum(rep.inputs.rejected.values())
            res.queue_dropped[reg] = sum(rep.inputs.dropped.values())
        if grew:
            last_change = time.monotonic()
        done = len(res.received) == n_shards and all(res.received.get(k, 0) >= v for k, v in res.expected.items())
        if done or time.monotonic() - last_change > 3.0:
            break
        time.sleep(0.2)


def _wait_port(port: int) -> None:
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise Unavailable(f"router did not listen on port {port}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="cp-bench e2e",
        description=__doc__.split("\n\n")[1],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--agents", type=int, nargs="+", default=[10, 100, 500])
    p.add_argument("--shards", type=int, nargs="+", default=[1, 2, 4], choices=[1, 2, 4])
    p.add_argument("--seconds", type=float, default=10.0, help="measured seconds per case")
    p.add_argument("--warmup", type=float, default=3.0, help="seconds before measuring")
    p.add_argument("--map-m", type=float, default=400.0, help="side of the square map, metres")
    p.add_argument("--resolution", type=float, default=0.5, help="grid cell, metres")
    p.add_argument(
        "--workers", type=int, nargs="+", default=[0], help="view workers per shard (cp-fusion --workers), each"
    )
    p.add_argument("--json", type=Path, default=None, help="also write every case's figures here")
    a = p.parse_args(argv)
    print(
        f"== cp-bench e2e: {a.map_m:g} m map, {a.resolution:g} m cells, 10 Hz agents, tiles grown by "
        f"{OVERLAP_M:g} m, zones of {ZONE_M:g} m, {a.seconds:g} s measured after {a.warmup:g} s; load average "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs =="
    )
    print(
        "| agents | shards | view workers per shard | CPU % of the machine (all processes) | "
        "grids/s per shard (and without any CPM) | newest CPM age p50 ms | p99 ms | "
        "oldest CPM age p99 ms | "
        "jitter p99 ms | CPM kB/s sent | CPM kB/s delivered | grids+reports kB/s | CPU % router | "
        "CPU % publishers | CPU % shards | CPMs dropped (counted by the shards' inbox) | stale agent-steps | CPMs superseded | "
        "core step p50/p99 ms |"
    )
    print("|" + "---|" * 19)
    out = []
    for n in a.agents:
        for s in a.shards:
            for w in a.workers:
                res = run_case(n, s, a.seconds, a.warmup, a.map_m, a.resolution, workers=w)
                summary = summarize(res)
                summary["dropped"] = dropped(res)
                out.append(summary)
                print_row(summary, res)
    print_capacity(a, out)
    if any(s["machine_cpu_pct"] >= SATURATED for s in out):
        print(
            f"saturated: the processes of the case used >= {SATURATED:.0f} % of the machine's {os.cpu_count()} "
            "CPUs, so its shards stepped as fast as the CPU let them, not at 10 Hz: its ages measure the "
            "machine, not the middleware (fewer agents per shard, or more cores)"
        )
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
