"""cp-fusion: the fusion server. Subscribes to CPMs, runs the core each period, publishes
the fused grid, the uncertainty map and the reliability report for its region.

Input handling (all counted in the report's ``inputs``, none fatal):

* rejected: payloads that fail validation, by reason and field (``codec.Rejected``), and
  CPMs refused admission before anything is stored (``admission.py``: stamps, identities, cap);
  those on a held station's key also in ``rejected_held``, as the queue's drops of such keys are
  in ``dropped_held``: a flood's losses and an admitted station's are told apart, each exactly;
* duplicates: a (station, seq) already seen; out_of_order: older than the freshest held;
* superseded: several CPMs of one station waited at once; the newest was taken (a step fuses
  only each station's newest) and the older ones were counted without being decoded. A CPM
  on the key of a station the server holds whose header stamp is already older than
  ``--max-age-ms`` is refused (``too_old``) before full validation;
* stale: at fusion time, the freshest CPM of an agent is older than ``--max-age-ms``: the
  agent is left out of that step (its cells keep the prior) until a fresh CPM arrives;
* gone / evicted: the agent's token dropped, or it fell silent: its state is forgotten;
* errors: a failed step (a bug, never a message), by type; a health-only report goes out.

The server's clock is the run's clock: the simulator's Clock messages when they are flowing
(so lock-step runs faster than real time work), otherwise wall-clock UTC.
"""

from __future__ import annotations

import sys
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from cp_schemas import cli, codec, config_tree, keys, models, signing
from cp_schemas.bus import Bus, Received
from cp_schemas.geometry import tiles
from cp_schemas.sources import SourceTracker

from . import adapters
from .admission import FUTURE, TOO_OLD, Admission, merged_drops, policy_for
from .config import ServerConfig
from .core.pipeline import FusionCore
from .options import file_static_map
from .server_args import build_parser, config_from_args, old_flags_to_paths
from .status import status_line
from .view_workers import ViewWorkers


@dataclass
class AgentState:
    """What the server holds about one agent between fusion steps."""

    latest: models.CPM | None = None
    sensors: list[models.SensorInfo] = field(default_factory=list)
    seen: OrderedDict = field(default_factory=OrderedDict)  # recent seqs, bounded
    ages_ms: list[float] = field(default_factory=list)
    key: str = ""  # the key its CPMs arrive on (served first by the intake)


class FusionServer:
    """The I/O shell around ``FusionCore``: intake, clock, periodic step, publishing."""

    def __init__(self, cfg: ServerConfig, bus: Bus, log, static: np.ndarray | None = None) -> None:
        """``static``: the occluder grid of ``region.static_map FILE`` when the caller has read it."""
        self.cfg = cfg
        self.bus = bus
        self.log = log
        self.fusion_config = cfg.fusion_config()
        if static is None:
            static = file_static_map(cfg.region.static_map, cfg.region.static_map_sha256, self.fusion_config.grid)
        self.view_workers = ViewWorkers(cfg.run.workers) if cfg.run.workers else None
        self.core = FusionCore(self.fusion_config, static_occluders=static, views_fn=self.view_workers)
        self.agents: dict[int, AgentState] = {}
        self.health = models.InputHealth()
        self.admission = Admission(policy_for(cfg))
        self.sources = SourceTracker()
        self.gone: set[int] = set()
        self.held_keys: frozenset[str] = frozenset()  # the keys of the stations held (served first)
        self.seq = 0
        self.sim_clock: tuple[models.Clock, float] | None = None  # (last tick, monotonic at receipt)
        self.last_stamp_ns: int | None = None  # --fusion-stamp sim-step: the last grid's step
        self.static_loaded = cfg.region.static_map != "truth"
        s = cfg.scenario
        # bounded by items and bytes, fair between stations, oversize CPMs dropped uncopied
        self.cpms = bus.subscribe(
            tiles.cpm_keyexprs(s, cfg.region.tile, cfg.region.overlap_m, cfg.region.zone_m),
            maxsize=20000,
            max_bytes=64 * 2**20,
            max_item_bytes=codec.MAX_PAYLOAD_BYTES[models.CPM],
        )
        self.intake_budget_s = min(0.25 * cfg.output.period_ms / 1000.0, 0.05)
        self.clock_in = bus.subscribe(keys.clock(s), maxsize=100)
        self.truth_in = bus.subscribe(keys.truth(s), maxsize=4) if cfg.region.static_map == "truth" else None
        self.presence = bus.watch_alive(s, role="agent")
        self.k_grid = keys.grid(s, cfg.region.name)
        self.k_unc = keys.uncertainty(s, cfg.region.name)
        self.k_rel = keys.reliability(s, cfg.region.name)
        bus.declare_alive(s, "fusion", cfg.region.name)
        self.step_ms: list[float] = []
        self.steps = 0
        self.config_json = cfg.recorded_json()
        self.reports_sent = 0
        # --follow: recorded grids (from a replay) to recompute, and the CPMs they name
        self.follow_in = bus.subscribe(keys.grid(s, cfg.run.follow), maxsize=100000) if cfg.run.follow else None
        self.pending: list[tuple[models.FusedGrid, float]] = []
        self.by_ref: OrderedDict = OrderedDict()

    # -- clock ---------------------------------------------------------------------
    def now_ns(self) -> int:
        """Fusion time: the simulator's clock (advanced by its real-time factor since the
        last tick) when it is flowing or when ``--clock sim``; otherwise UTC."""
        if self.cfg.output.clock != "wall" and self.sim_clock is not None:
            clk, at = self.sim_clock
            since = time.monotonic() - at
            if self.cfg.output.clock == "sim" or since < 1.0:
                ahead = since * clk.rt_factor if clk.pace == "realtime" else 0.0
                return clk.time_ns + int(ahead * 1e9)
        return time.time_ns()

    def stamp_ns(self) -> int | None:
        """A step's fusion time: ``now_ns``, or with ``--fusion-stamp sim-step`` the simulator's
        latest step while its clock flows (None: no step since the last grid's)."""
        if self.cfg.output.stamp == "sim-step" and self.cfg.output.clock != "wall" and self.sim_clock is not None:
            clk, at = self.sim_clock
            if self.cfg.output.clock == "sim" or time.monotonic() - at < 1.0:
                if clk.time_ns == self.last_stamp_ns:
                    return None
                self.last_stamp_ns = clk.time_ns
                return int(clk.time_ns)
        return self.now_ns()

    def count_reject(self, label: str, n: int = 1, key: str | None = None) -> None:
        """Count ``n`` rejections; ``key``: the key they came on (a held station's: also in
        ``rejected_held``)."""
        self.health.rejected[label] = self.health.rejected.get(label, 0) + n
        if key is not None and key in self.held_keys:
            self.health.rejected_held[label] = self.health.rejected_held.get(label, 0) + n

    def count_error(self, where: str, err: Exception) -> None:
        label = f"{where}:{type(err).__name__}"
        self.health.errors[label] = self.health.errors.get(label, 0) + 1
        self.log.exception("%s failed; continuing", where)

    def guarded(self, step_fn):
        """Intake, then ``step_fn()``; an exception in either is counted and logged, never
        fatal (one bad step must not end the server), and a failed step still publishes a
        health report. Returns the step's result, or None."""
        try:
            self.intake()
        except Exception as err:
            self.count_error("intake", err)
        try:
            return step_fn()
        except Exception as err:
            self.count_error("step", err)
            try:
                self._publish_health(self.now_ns())
            except Exception as err2:
                self.count_error("health", err2)
            return None

    # -- intake --------------------------------------------------------------------
    def backlog(self) -> bool:
        """CPMs are waiting in the inbox."""
        return self.cpms.qsize() > 0

    def intake(self, budget_s: float | None = None) -> None:
        """Take in what arrived: decoding CPMs for at most ``budget_s`` (default: the intake budget)."""
        for r in self.clock_in.drain():
            if isinstance(r.msg, models.Clock):
                self.sim_clock = (r.msg, time.monotonic())
        if self.truth_in is not None and not self.static_loaded:
            for r in self.truth_in.drain():
                if isinstance(r.msg, models.GroundTruth):
                    self._load_static(r.msg)
                    break
        alive = {int(i) for i in self.presence.alive_idents("agent") if i.isdigit()}
        now = self.now_ns()
        budget = self.intake_budget_s if budget_s is None else budget_s
        if self.follow_in is not None:  # --follow needs every CPM a recorded grid names: all, in order
            for r in self.cpms.drain(budget_s=budget):
                self.health.received += 1
                self._take(r, alive, now)
        else:
            self.held_keys = frozenset(st.key for st in self.agents.values() if st.key)
            self.cpms.prefer(self.held_keys)
            for batch in self.cpms.batches(budget):
                self._take_newest(batch, alive, now)
        while (ev := self.presence.get(timeout=0)) is not None:
            try:
                sid = int(ev.ident)
            except ValueError:
                continue
            if ev.alive:
                self.gone.discard(sid)
                self.log.info("agent %d joined", sid)
            else:
                self.gone.add(sid)
                self._drop_station(sid)
                self.log.warning("agent %d gone (liveliness lost)", sid)
        for sid in self.admission.silent():
            self._drop_station(sid)
            self.health.evicted += 1

    def _take_newest(self, batch: list[Received], alive: set[int], now: int) -> None:
        """One station key's waiting CPMs (oldest first): the newest that becomes the station's
        latest is kept; the older ones it supersedes are counted, not decoded (a step fuses only
        each station's newest). Those that fail before it are counted as always."""
        self.health.received += len(batch)
        for i in range(len(batch) - 1, -1, -1):
            if self._take(batch[i], alive, now):
                self._count_superseded(batch[:i], now)
                return

    def _count_superseded(self, older: list[Received], now: int) -> None:
        """Count the CPMs a newer one of their station replaced. One stamped in the future
        (read cheaply, ``codec.stamp_hint``) is refused as such, not counted as superseded: a
        future stamp is an attack on the station's state, and users must see it by its name."""
        for r in older:
            hint = r.msg.header.generation_time_ns if isinstance(r.msg, models.CPM) else codec.stamp_hint(r.payload)
            if hint is not None and self.admission.stamp(hint, now) == FUTURE:
                self.count_reject(FUTURE, key=r.key)
            else:
                self.health.superseded += 1

    def _take(self, r: Received, alive: set[int], now: int) -> bool:
        """Validate and admit one CPM (decoding it here unless done); True when it became its
        station's latest. Every refusal is counted by reason."""
        if r.msg is None and r.rejected is None:
            if (held := self._too_old_hint(r, now)) is not None:
                self.count_reject(TOO_OLD, key=r.key)
                self.admission.heard(held)  # late, not silent: a flood delaying it must not evict it
                return False
            self.cpms.decode(r)
        if r.msg is None:
            assert r.rejected is not None
            self.count_reject(r.rejected.label, key=r.key)
            return False
        cpm = r.msg
        assert isinstance(cpm, models.CPM)
        sid = cpm.header.station_id
        try:
            key_sid = keys.parse(r.key).station_id
        except keys.KeyError_:
            key_sid = None
        if key_sid != sid:
            self.count_reject("station_id_mismatch:header.station_id", key=r.key)
            return False
        verdict = self.admission.stamp(cpm.header.generation_time_ns, now) or self.admission.station(sid, alive)
        if verdict is not None:
            self.count_reject(verdict, key=r.key)
            if verdict == TOO_OLD and sid in self.agents:
                self.admission.heard(sid)
            return False
        if self.sources.heard(sid, r.source):  # two sessions on one station key: fuse neither
            self.health.duplicate_source += 1
            if (both := self.agents.get(sid)) is not None:
                both.latest = None
            return False
        st = self.agents.setdefault(sid, AgentState())
        st.key = r.key
        self.gone.discard(sid)
        seq = cpm.header.seq
        if seq in st.seen and st.seen[seq] == cpm.header.generation_time_ns:
            self.health.duplicates += 1
            return False
        st.seen[seq] = cpm.header.generation_time_ns
        self.health.accepted += 1
        while len(st.seen) > 256:
            st.seen.popitem(last=False)
        if cpm.sensors:
            st.sensors = cpm.sensors
        if self.follow_in is not None:
            self.by_ref[(sid, seq, cpm.header.generation_time_ns)] = (cpm, st.sensors)
            while len(self.by_ref) > 100000:
                self.by_ref.popitem(last=False)
        st.ages_ms.append((self.now_ns() - cpm.header.generation_time_ns) / 1e6)
        del st.ages_ms[:-200]
        if st.latest is not None and cpm.header.generation_time_ns <= st.latest.header.generation_time_ns:
            self.health.out_of_order += 1
            return False
        st.latest = cpm
        return True

    def _too_old_hint(self, r: Received, now: int) -> int | None:
        """The station, when ``r`` is a CPM on the key of a station the server holds whose header
        stamp (read cheaply, ``codec.stamp_hint``) is already too old: refused before full
        validation. On any other key a CPM is validated first, so hostile input is counted by
        what is wrong with it. (Who may put on a held station's key could send it fresh CPMs as
        well: that such a CPM keeps the station from eviction grants nothing more.)"""
        hint = codec.stamp_hint(r.payload)
        if hint is None:
            return None
        try:
            sid = keys.parse(r.key).station_id
        except keys.KeyError_:
            return None
        return sid if sid in self.agents and self.admission.stamp(hint, now) == TOO_OLD else None

    def _drop_station(self, sid: int) -> None:
        """Forget everything held about one station (it left, or fell silent)."""
        self.agents.pop(sid, None)
        self.admission.forget(sid)
        self.sources.forget(sid)
        self.core.forget(sid)

    def _load_static(self, gt: models.GroundTruth) -> None:
        grid = adapters.static_map(self.core.spec, gt.occluders)
        self.core = FusionCore(self.fusion_config, static_occluders=grid, views_fn=self.view_workers)
        self.static_loaded = True
        self.log.info(
            "static occluder map from ground truth: %d polygons, %d cells", len(gt.occluders), int(grid.sum())
        )

    # -- one period ----------------------------------------------------------------
    def step(self) -> models.ReliabilityReport | None:
        if not self.static_loaded:
            return None  # --static-map truth: no step before the map is known (a core made
            # without it and then replaced would make the run irreproducible from its log)
        stamp = self.stamp_ns()
        if stamp is None:
            return None
        now = stamp
        max_age_ns = int(self.cfg.admission.max_age_ms * 1e6)
        inputs, used, ages = [], [], {}
        stale_now = 0
        for sid in sorted(self.agents):
            st = self.agents[sid]
            if st.latest is None:
                continue
            age_ns = now - st.latest.header.generation_time_ns
            if age_ns > max_age_ns:
                stale_now += 1
                continue
            inputs.append(adapters.agent_input(st.latest, st.sensors))
            used.append(st.latest)
            ages[sid] = age_ns / 1e6
        self.health.stale += stale_now
        return self._step_and_publish(now, inputs, used, ages)

    def step_follow(self) -> int:
        """--follow: recompute each followed (recorded) grid's step with the CPMs it names.
        Waits up to 1 s for named CPMs that have not arrived yet; returns steps done."""
        assert self.follow_in is not None
        for r in self.follow_in.drain():
            if isinstance(r.msg, models.FusedGrid):
                self.pending.append((r.msg, time.monotonic()))
        done = 0
        while self.pending and self.static_loaded:
            g, since = self.pending[0]
            found = [self.by_ref.get((i.station_id, i.seq, i.generation_time_ns)) for i in g.header.inputs]
            if any(f is None for f in found) and time.monotonic() - since < 1.0:
                break
            self.pending.pop(0)
            missing = sum(f is None for f in found)
            if missing:
                self.count_reject("follow_missing_input", missing)
            present = [f for f in found if f is not None]
            inputs = [adapters.agent_input(c, sens) for c, sens in present]
            self._step_and_publish(g.header.generation_time_ns, inputs, [c for c, _ in present], {})
            done += 1
        return done

    def _step_and_publish(
        self, now: int, inputs: list, used: list[models.CPM], ages: dict[int, float]
    ) -> models.ReliabilityReport:
        t0 = time.perf_counter()
        out = self.core.step(now, inputs)
        self.seq += 1
        refs = adapters.input_refs(used)
        enc = self.cfg.output.grid_encoding
        tile = self.cfg.region.tile
        grid = adapters.fused_grid_msg(
            out, self.cfg.region.name, self.seq, self.cfg.fusion.tracking_mode, refs, enc, tile
        )
        unc = adapters.uncertainty_msg(out, self.cfg.region.name, self.seq, self.cfg.fusion.uncertainty_band, enc, tile)
        self._refresh_health()
        joint = out.joint_fov
        report = models.ReliabilityReport(
            header=adapters.region_header(self.cfg.region.name, now, self.seq, out.station_ids),
            agents=[adapters.agent_reliability(r, ages.get(r.station_id, 0.0)) for r in out.reports],
            uncertain_fraction=float(out.uncertain_fraction),
            fov_coverage=float(joint.mean()) if joint.size else 0.0,
            inputs=self.health.model_copy(deep=True),
            timings_ms={k: v * 1e3 for k, v in out.timing.items()},
            config_json=self._config_due(),
        )
        self.bus.publish(self.k_grid, grid, large=True)
        self.bus.publish(self.k_unc, unc, large=True)
        self.bus.publish(self.k_rel, report, large=True)
        self.step_ms.append((time.perf_counter() - t0) * 1e3)
        del self.step_ms[:-100]
        self.steps += 1
        return report

    def _config_due(self) -> str:
        """The configuration for the next report: in the first and every ``CONFIG_EVERY``-th
        (a log cut anywhere holds it within seconds), not in each of the 10 per second."""
        due = self.reports_sent % models.CONFIG_EVERY == 0
        self.reports_sent += 1
        return self.config_json if due else ""

    def _refresh_health(self) -> None:
        self.health.dropped = merged_drops([self.cpms, self.clock_in, self.truth_in, self.follow_in])
        self.health.dropped_held, held_senders = self.cpms.preferred_drops()
        self.health.dropped_senders = dict(self.cpms.worst_senders(8)) | held_senders
        cap = models.MAX_AGENTS
        alive = sorted(int(i) for i in self.presence.alive_idents("agent") if i.isdigit())
        self.health.agents_alive = alive[:cap]
        while len(self.gone) > cap:  # a token storm must not make the report unpublishable
            self.gone.discard(min(self.gone))
        self.health.agents_gone = sorted(self.gone)
        self.health.duplicate_source_stations = self.sources.conflicted()[:cap]

    def _publish_health(self, now: int) -> None:
        """A report with no grid behind it: a failed step still says so on the bus."""
        self.seq += 1
        self._refresh_health()
        report = models.ReliabilityReport(
            header=adapters.region_header(self.cfg.region.name, now, self.seq, []),
            inputs=self.health.model_copy(deep=True),
            config_json=self._config_due(),
        )
        self.bus.publish(self.k_rel, report, large=True)


@cli.entry_point("cp-fusion")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(old_flags_to_paths(sys.argv[1:] if argv is None else list(argv)))
    log = cli.setup_logging(args.log_level, "cp-fusion")
    try:
        cfg = config_from_args(args)
        if args.print_config:
            print(config_tree.dump(cfg))
            return 0
        policy_for(cfg)
        fusion = cfg.fusion_config()  # a tile off the cell lattice is a settings error, not a crash
        static = file_static_map(cfg.region.static_map, cfg.region.static_map_sha256, fusion.grid)
    except ValueError as err:  # a bad region.static_map FILE or admission.admit fails here, in one line
        cli.fail(log, f"invalid settings: {err}")
    log = cli.setup_logging(args.log_level, f"cp-fusion[{cfg.region.name}]")
    if cfg.run.follow is not None and cfg.run.follow == cfg.region.name:
        cli.fail(log, "run.follow must name another region than region.name (it would follow itself)")
    stop = cli.stop_event()
    import cv2

    cv2.setNumThreads(1)  # the core splits its work over its own threads (core.parallel): no nested pools
    with Bus(cfg.bus) as bus:
        bus.signer = signing.signer_for(args.signing_key, cfg.bus.secure, log, "grids, uncertainty maps and reports")
        server = FusionServer(cfg, bus, log, static)
        spec = server.core.spec
        log.info(
            "region %s: %dx%d cells of %.2f m, x %.1f..%.1f y %.1f..%.1f, period %.0f ms, max age %.0f ms, tracking %s",
            cfg.region.name,
            spec.width,
            spec.height,
            spec.resolution,
            spec.extent[0],
            spec.extent[2],
            spec.extent[1],
            spec.extent[3],
            cfg.output.period_ms,
            cfg.admission.max_age_ms,
            cfg.fusion.tracking_mode,
        )
        period = cfg.output.period_ms / 1000.0
        t0 = time.monotonic()
        last_status = t0
        k = 0
        while not stop.is_set() and cfg.run.follow is not None:
            stepped = server.guarded(server.step_follow)
            if not stepped:
                time.sleep(0.005)
            if cfg.run.duration_s and time.monotonic() - t0 >= cfg.run.duration_s:
                break
            if time.monotonic() - last_status >= cfg.run.status_every_s:
                last_status = time.monotonic()
                log.info("%s", status_line(server))
        while not stop.is_set() and cfg.run.follow is None:
            k += 1
            deadline = t0 + k * period
            while (wait := deadline - time.monotonic()) > 0 and not stop.is_set():
                if not server.backlog():  # with CPMs waiting, decode them now: sleeping lets them go stale
                    time.sleep(min(wait, 0.02))
                server.intake(min(server.intake_budget_s, max(deadline - time.monotonic(), 0.001)))
            if cfg.run.duration_s and time.monotonic() - t0 >= cfg.run.duration_s:
                break
            if deadline < time.monotonic() - period:
                k = int((time.monotonic() - t0) / period)  # overrun: skip missed periods, don't burst
            server.guarded(server.step)
            if time.monotonic() - last_status >= cfg.run.status_every_s:
                last_status = time.monotonic()
                log.info("%s", status_line(server))
        log.info("stopped: %s", status_line(server))
        if server.view_workers is not None:
            server.view_workers.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
