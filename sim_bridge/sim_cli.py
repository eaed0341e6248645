"""cp-sim: run SUMO (libsumo, in this process) and publish ground truth, the clock and one
virtual view per connected vehicle on the Zenoh bus.

    cp-sim --scenario roundabout --duration 60                      # lock-step, as fast as possible
    cp-sim --scenario roundabout --pace realtime --rt-factor 2      # twice real time
    cp-sim --sumocfg other/x.sumocfg --scenario x --connected count:6 --seed 3
    cp-sim --loc-noise 1.0 --station-loc-noise 3=2.0 --fov 120 --range 60

Keys (cp_schemas.keys): cp/<s>/clock (every step), cp/<s>/truth (every --truth-every steps),
cp/<s>/view/<station_id> (every --view-every steps). Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from cp_schemas import cli, keys, map_service, mapframe
from cp_schemas.bus import Bus, add_bus_arguments, bus_config_from_args
from cp_schemas.cli import entry_point, stop_event
from cp_schemas.errors import ConfigurationError

from .sim_args import (
    add_agent_sync_arguments,
    add_output_arguments,
    add_publish_arguments,
    add_run_arguments,
    add_sensor_arguments,
    add_stamp_arguments,
    add_world_arguments,
    sensor_config_from_args,
    station_configs,
)
from .world import wire
from .world.region import crop_rows, keep_box
from .world.sensors import SensorConfig, SensorScene, VirtualSensor
from .world.sumo_world import SumoWorld, parse_connected, scenario_sumocfg

log = logging.getLogger("cp-sim")


def build_parser() -> argparse.ArgumentParser:
    p = cli.ArgumentParser(
        prog="cp-sim", description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_run_arguments(p)
    add_publish_arguments(p)
    add_agent_sync_arguments(p)
    add_stamp_arguments(p)
    add_world_arguments(p)
    add_output_arguments(p)
    add_sensor_arguments(p)
    add_bus_arguments(p)
    return p


class _Stop:
    """SIGINT/SIGTERM seen: ``cli.stop_event`` (signal-safe; the bus stops waiting for its
    router on it; a second signal while stopping ends the process)."""

    def __init__(self) -> None:
        self._event = stop_event()

    @property
    def flag(self) -> bool:
        return self._event.is_set()


def run(args: argparse.Namespace) -> int:
    cfg_path = args.sumocfg if args.sumocfg is not None else scenario_sumocfg(args.scenario)
    sensor_cfg = sensor_config_from_args(args)
    per_station = station_configs(sensor_cfg, args)
    occl_types = tuple(args.occluder_types.split(",")) if args.occluder_types else None
    from .world.occluder_types import load_type_map

    occl_map = load_type_map(args.occluder_map)
    parse_connected(args.connected)  # fail early on a bad spec
    count_region = _count_region(args.region, cfg_path, args.connected)
    stop = _Stop()

    with Bus(bus_config_from_args(args)) as bus:
        bus.declare_alive(args.scenario, "sim", "0")
        if args.wait_agents > 0 and not _wait_for_agents(bus, args, stop):
            return 130
        world = SumoWorld(
            cfg_path,
            seed=args.seed,
            connected=args.connected,
            step_length=args.step_length,
            occluder_types=occl_types,
            occluder_map=occl_map,
            count_region=count_region,
            count_reuse_ids=True,
            occluder_box=keep_box(count_region, sensor_cfg.range_m),
        )
        if world.occluders.classification is not None:
            log.info("%s", world.occluders.classification.summary())
        if args.settle > 0:
            world.step(int(round(args.settle / args.step_length)))
            log.info("settled %.0f s: %d vehicles", args.settle, len(world.vehicles))
        run = _SimRun(bus, args, world, sensor_cfg, per_station, count_region, stop)
        log.info(
            "%s: %d occluders, connected=%s, seed=%d, pace=%s%s, %s steps",
            cfg_path,
            len(world.occluders),
            args.connected,
            args.seed,
            args.pace,
            f" x{args.rt_factor:g}" if args.pace == "realtime" else "",
            run.n_steps if run.n_steps is not None else "until end",
        )
        hybrid = _start_hybrid(bus, args, world)
        offset_ns = _stamp_offset_ns(args, world, hybrid)
        map_service = _start_map_frame(bus, args, cfg_path, offset_ns)
        try:
            run.loop(hybrid, offset_ns)
        finally:
            if map_service is not None:
                map_service.close()
            run.finish(cfg_path)
            world.close()
    return 0


def _wait_for_agents(bus: Bus, args: argparse.Namespace, stop: _Stop) -> bool:
    """Hold the clock until --wait-agents agents are alive (or the timeout); False on a stop."""
    watch = bus.watch_alive(args.scenario, role="agent")
    deadline = time.monotonic() + args.wait_timeout
    while len(watch.alive_idents("agent")) < args.wait_agents and time.monotonic() < deadline:
        if stop.flag:
            return False
        watch.get(timeout=0.2)
    log.info("agents alive: %s", sorted(watch.alive_idents("agent")))
    return True


def _start_hybrid(bus: Bus, args: argparse.Namespace, world: SumoWorld):  # -> HybridMode | None
    if not args.hybrid:
        return None
    from .hybrid import HybridMode

    if args.pace != "realtime":
        log.warning("--hybrid without --pace realtime: real vehicles will not keep pace")
    hybrid = HybridMode(bus, args.scenario, world, timeout_s=args.real_timeout)
    log.info(
        "hybrid: stamps are UTC (offset %.3f s), real vehicles mirrored from %s",
        hybrid.time_offset_ns / 1e9,
        keys.all_of(args.scenario, "cpm"),
    )
    return hybrid


def _stamp_offset_ns(args: argparse.Namespace, world: SumoWorld, hybrid) -> int:
    """What is added to the simulation time to stamp messages: 0 (sim time) or the UTC offset."""
    if hybrid is not None:
        return int(hybrid.time_offset_ns)
    if args.stamps == "utc" or (args.stamps == "auto" and args.pace == "realtime" and args.rt_factor == 1.0):
        # Real time at x1: put the run's clock on UTC so every receiver can measure a
        # message's age against its own wall clock (cp-listen, fusion, the harness).
        offset_ns = (time.time_ns() // world.step_ns) * world.step_ns - world.time_ns
        log.info("stamps are UTC (offset %.3f s)", offset_ns / 1e9)
        return offset_ns
    return 0


class _SimRun:
    """One cp-sim run after set-up: pacing, what each step publishes, progress and the summary."""

    def __init__(
        self,
        bus: Bus,
        args: argparse.Namespace,
        world: SumoWorld,
        sensor_cfg: SensorConfig,
        per_station: dict[int, SensorConfig],
        count_region,
        stop: _Stop,
    ) -> None:
        self.bus, self.args, self.world, self.stop = bus, args, world, stop
        self.sensor_cfg, self.per_station = sensor_cfg, per_station
        self.k0 = world.step_count  # the run's steps are counted (and paced) from here
        self.truth_box = keep_box(count_region, sensor_cfg.range_m)  # truth: the region and what it can see
        self.occluders = wire.occluder_models(world.occluders)
        self.sensors: dict[int, VirtualSensor] = {}
        self.k_clock, self.k_truth = keys.clock(args.scenario), keys.truth(args.scenario)
        self.k_tgrid = keys.truth_grid(args.scenario)
        self.tgrid_spec = _truth_grid_spec(args.truth_grid)
        self.n_steps = int(round(args.duration / args.step_length)) if args.duration > 0 else None
        self.sent = {"views": 0, "truth": 0, "clock": 0, "bytes": 0}
        self.max_lag = 0.0
        self.t0 = self.last_progress = time.monotonic()
        self.cpm_in = self.watch_all = None
        if args.sync_agents:
            self.cpm_in = bus.subscribe(keys.all_of(args.scenario, "cpm"), maxsize=100000)
            self.watch_all = bus.watch_alive(args.scenario, role="agent")
        self.latest_gen: dict[int, int] = {}
        self.sync_waits = self.sync_timeouts = 0

    def loop(self, hybrid, offset_ns: int) -> None:
        args, world = self.args, self.world
        self.t0 = self.last_progress = time.monotonic()
        while not self.stop.flag:
            if self.n_steps is not None and world.step_count - self.k0 >= self.n_steps:
                break
            if self.n_steps is None and world.step_count > 0 and world.min_expected() == 0:
                break
            if args.pace == "realtime":
                self._pace()
            if hybrid is not None:
                hybrid.before_step()
            v = world.step()
            self._publish_step(v, offset_ns + world.time_ns, world.step_count)
            if world.step_count - self.k0 == int(round(10.0 / args.step_length)) and not world.stations:
                log.warning(
                    "no connected vehicle after 10 s simulated: check --connected %s (ids:a,b | type:NAME | count:N)",
                    args.connected,
                )
            if args.pace == "lockstep" and args.step_delay_ms > 0:
                time.sleep(args.step_delay_ms / 1000.0)
            self._progress(v, hybrid)

    def _pace(self) -> None:
        step_dt = self.args.step_length / max(self.args.rt_factor, 1e-9)
        deadline = self.t0 + (self.world.step_count - self.k0 + 1) * step_dt
        now = time.monotonic()
        if deadline > now:
            time.sleep(deadline - now)
        else:
            self.max_lag = max(self.max_lag, now - deadline)

    def _publish_step(self, v, t_ns: int, step: int) -> None:
        args, bus, sent = self.args, self.bus, self.sent
        sent["bytes"] += bus.publish(self.k_clock, wire.clock(t_ns, step, args.step_length, args.pace, args.rt_factor))
        sent["clock"] += 1
        if step % max(args.truth_every, 1) == 0:
            sent["bytes"] += bus.publish(
                self.k_truth, wire.ground_truth(crop_rows(v, self.truth_box), t_ns, step, self.occluders)
            )
            sent["truth"] += 1
        if args.truth_grid_every > 0 and step % args.truth_grid_every == 0:
            sent["bytes"] += bus.publish(self.k_tgrid, wire.truth_grid_msg(v, t_ns, step, self.tgrid_spec))
        if step % max(args.view_every, 1) == 0:
            self._publish_views(v, t_ns)
            if self.cpm_in is not None:
                published = {int(x) for x in v["station_id"][v["connected"] & ~v["external"]]}
                w, to = _sync(
                    self.cpm_in,
                    self.watch_all,
                    published,
                    self.latest_gen,
                    t_ns - int(args.sync_period_ms * 1e6) + 1,
                    args.sync_timeout_ms / 1e3,
                    self.stop,
                )
                self.sync_waits += w
                self.sync_timeouts += to

    def _publish_views(self, v, t_ns: int) -> None:
        """One virtual view per connected vehicle the simulator speaks for."""
        world, scene = self.world, SensorScene(v)
        for i in world.connected_indices():
            if v["external"][i]:
                continue  # a real vehicle's mirror: it speaks for itself
            sid = int(v["station_id"][i])
            s = self.sensors.get(sid)
            if s is None:
                c = self.per_station.get(sid, self.sensor_cfg)
                s = self.sensors[sid] = VirtualSensor(sid, c, seed=self.args.seed)
                log.info("t=%.1fs station %d = vehicle %s joined", world.time_s, sid, v["id"][i])
            obs = s.observe(scene, int(i), world.occluders, t_ns)
            self.sent["bytes"] += self.bus.publish(keys.view(self.args.scenario, sid), wire.agent_view(obs))
            self.sent["views"] += 1

    def _progress(self, v, hybrid) -> None:
        now = time.monotonic()
        if self.args.quiet or now - self.last_progress < self.args.progress_every:
            return
        self.last_progress = now
        w = self.world
        log.info(
            "t=%.1fs step=%d vehicles=%d connected=%d steps/s=%.0f views=%d MB=%.1f lag=%.3fs",
            w.time_s,
            w.step_count,
            len(v),
            int(v["connected"].sum()),
            w.step_count / max(now - self.t0, 1e-9),
            self.sent["views"],
            self.sent["bytes"] / 1e6,
            self.max_lag,
        )
        if hybrid is not None:
            log.info("hybrid: %s", hybrid.status())

    def finish(self, cfg_path: Path) -> None:
        """The closing line and, with --summary-json, the run's summary file."""
        args, world, sent = self.args, self.world, self.sent
        wall = time.monotonic() - self.t0
        log.info(
            "done: %d steps (%.1f s simulated) in %.1f s wall (%.0f steps/s); sent %d clock, "
            "%d truth, %d views, %.1f MB; max realtime lag %.3f s",
            world.step_count,
            world.time_s,
            wall,
            world.step_count / max(wall, 1e-9),
            sent["clock"],
            sent["truth"],
            sent["views"],
            sent["bytes"] / 1e6,
            self.max_lag,
        )
        if self.cpm_in is not None:
            log.info("agent sync: %d waits, %d timeouts", self.sync_waits, self.sync_timeouts)
        if args.summary_json is None:
            return
        summary = {
            "sumocfg": str(cfg_path),
            "scenario": args.scenario,
            "seed": args.seed,
            "pace": args.pace,
            "rt_factor": args.rt_factor,
            "steps": world.step_count,
            "sim_s": world.time_s,
            "wall_s": wall,
            "steps_per_s": world.step_count / max(wall, 1e-9),
            "max_realtime_lag_s": self.max_lag,
            "sent": sent,
            "stations": world.stations,
            "sync": {"waits": self.sync_waits, "timeouts": self.sync_timeouts} if self.cpm_in is not None else None,
            "occluders": len(world.occluders),
        }
        Path(args.summary_json).write_text(json.dumps(summary, indent=2))


def _start_map_frame(bus, args: argparse.Namespace, cfg_path: Path, offset_ns: int):
    """Publish the scenario's geo-reference (cp/<s>/map), retained, for the whole run."""
    frame = mapframe.resolve(args.scenario, cfg_path, args.origin, utc_offset_ns=0 if offset_ns else time.time_ns())
    if frame is None:
        log.warning(
            "no WGS84 origin for %s: pass --origin LAT,LON[,ALT] or add %s beside it; "
            "without it no cp/%s/map is published and ETSI bridges cannot geo-reference CPMs",
            cfg_path,
            mapframe.ORIGIN_FILE,
            args.scenario,
        )
        return None
    log.info(
        "map frame origin %s (%s) on %s", frame.origin.as_text(), frame.origin_source, keys.map_frame(args.scenario)
    )
    return map_service.MapFrameService(bus, frame)


def _sync(
    inbox, watch, published: set[int], latest: dict[int, int], need_ns: int, timeout_s: float, stop: _Stop
) -> tuple[int, int]:
    """Wait until each live agent in ``published`` has a CPM generated at or after need_ns."""
    alive = {int(i) for i in watch.alive_idents("agent") if str(i).isdigit()}
    pending = {s for s in published & alive if latest.get(s, -1) < need_ns}
    if not pending:
        return 0, 0
    deadline = time.monotonic() + timeout_s
    while pending and not stop.flag:
        left = deadline - time.monotonic()
        if left <= 0:
            return 1, 1
        r = inbox.get(timeout=min(left, 0.05))
        while r is not None:
            if r.msg is not None:
                sid = r.msg.header.station_id
                latest[sid] = max(latest.get(sid, -1), r.msg.header.generation_time_ns)
            r = inbox.get(timeout=0)
        alive = {int(i) for i in watch.alive_idents("agent") if str(i).isdigit()}
        pending = {s for s in pending & alive if latest.get(s, -1) < need_ns}
    return 1, 0


def _count_region(text: str | None, sumocfg: Path, connected: str):
    """--region for the count:N rule (None: the whole network)."""
    if text is None:
        return None
    from .world.aoi import net_file_of
    from .world.region import auto_region, parse_region

    r = parse_region(text)
    if r == "net":
        return None
    if isinstance(r, tuple):
        return auto_region(sumocfg, net_file_of(sumocfg), r[1])
    return r


def _truth_grid_spec(text: str):
    """--truth-grid CX,CY,N,RES -> GridSpec (a square of N cells of RES metres round CX,CY)."""
    from cp_schemas.geometry.grid import GridSpec

    try:
        cx, cy, n, res = (float(v) for v in text.split(","))
        half = int(n) * res / 2.0
        return GridSpec(origin_x=cx - half, origin_y=cy - half, resolution=res, width=int(n), height=int(n))
    except ValueError as err:
        raise ConfigurationError(f"--truth-grid must be CX,CY,N,RES with N >= 1 and RES > 0 ({err})") from None


@entry_point("cp-sim")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s cp-sim %(message)s",
        datefmt="%H:%M:%S",
    )
    try:
        return run(args)
    except (FileNotFoundError, ValueError) as e:
        print(f"cp-sim: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
