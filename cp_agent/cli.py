"""cp-agent: one connected agent (virtual or real) publishing its CPMs on the bus.

One process per agent. The view source is pluggable (``--source sim``, ``--source
replay-file TRACE``, ``--source real ...``); rate, delay, jitter and loss are applied
here, identically for every source.
"""

from __future__ import annotations

import argparse
import time

from cp_schemas import attacks, cli, models, signing
from cp_schemas.bus import Bus, bus_config_from_args

from . import sources
from .link import LinkConfig
from .sender import CpmSender


def build_parser() -> argparse.ArgumentParser:
    p = cli.parser(
        "cp-agent",
        "Publish one agent's Collective Perception Messages on the bus, "
        "with configurable rate, delay (+ jitter) and loss.",
    )
    p.add_argument("--station-id", type=int, required=True, help="ETSI station id of this agent")
    p.add_argument(
        "--station-type",
        type=int,
        default=int(models.StationType.PASSENGER_CAR),
        help="ETSI station type (5 = passenger car)",
    )
    p.add_argument(
        "--source",
        nargs="+",
        required=True,
        metavar=("NAME", "ARG"),
        help=f"where views come from: {', '.join(sources.REGISTRY)}; e.g. "
        "'--source replay-file trace.ndjson' or '--source sim'",
    )
    p.add_argument("--rate-hz", type=float, default=10.0, help="CPM generation rate (ETSI: at most 10 Hz)")
    p.add_argument("--delay-ms", type=float, default=0.0, help="added one-way delay, mean")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="added delay, standard deviation")
    p.add_argument("--loss", type=float, default=0.0, help="probability that a CPM is dropped (0..1)")
    p.add_argument("--seed", type=int, default=None, help="seed for loss/jitter draws (default: station id)")
    p.add_argument(
        "--etsi-rules",
        action="store_true",
        help="include objects by ETSI rules (new, moved >4 m, speed >0.5 m/s, heading >4 deg, 1 s). "
        "For message-size and channel-load studies: cp-fusion reads every CPM as the agent's "
        "complete view, so objects left out of a CPM are fused as free space",
    )
    p.add_argument(
        "--zone-m",
        type=float,
        default=0.0,
        help="publish on the zone-routed key cp/<s>/cpm/<id>/z<ix>_<iy> of zones this many metres "
        "wide (region sharding; cp-fusion --zone-m must match); 0: the plain key",
    )
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: run on)")
    p.add_argument("--status-every", type=float, default=5.0, help="seconds between status lines")
    p.add_argument(
        "--attack",
        default=None,
        metavar="NAME[:ARGS]",
        help="misbehave (for detection tests): " + ", ".join(attacks.DEFAULTS) + "; see cp_schemas.attacks",
    )
    p.add_argument("--attack-seed", type=int, default=None, help="seed of the attack's draws (default: station id)")
    signing.add_signing_key_argument(p, "every CPM (a per-station key; cp-listen --trust-key shows the verdict)")
    sources.add_all_arguments(p)
    return p


class Senders:
    """The agent's sender, and (a Sybil attack) one more per invented station, each with its
    own key and liveliness token."""

    def __init__(self, bus: Bus, args: argparse.Namespace, link_cfg: LinkConfig, log) -> None:
        self.bus, self.args, self.link_cfg, self.log = bus, args, link_cfg, log
        self.by_station: dict[int, CpmSender] = {}
        self.main = self.get(args.station_id)

    def get(self, station_id: int) -> CpmSender:
        s = self.by_station.get(station_id)
        if s is None:
            s = self.by_station[station_id] = CpmSender(
                self.bus,
                self.args.scenario,
                station_id,
                self.link_cfg,
                station_type=models.StationType(self.args.station_type),
                etsi_rules=self.args.etsi_rules,
                log=self.log,
                zone_m=self.args.zone_m,
            )
            self.bus.declare_alive(self.args.scenario, "agent", station_id)
        return s

    def close(self) -> None:
        for s in self.by_station.values():
            s.close(flush=True)


@cli.entry_point("cp-agent")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = cli.setup_logging(args.log_level, f"cp-agent[{args.station_id}]")
    try:
        link_cfg = LinkConfig(
            rate_hz=args.rate_hz,
            delay_ms=args.delay_ms,
            jitter_ms=args.jitter_ms,
            loss=args.loss,
            seed=args.station_id if args.seed is None else args.seed,
        )
    except ValueError as err:
        cli.fail(log, f"invalid link settings: {err}")
    if args.zone_m < 0:
        cli.fail(log, "--zone-m must be >= 0")
    if not 0 <= args.station_id < 2**32:
        cli.fail(log, "--station-id must be in 0 .. 2^32-1")
    try:
        attack = (
            attacks.parse(args.attack, args.station_id if args.attack_seed is None else args.attack_seed)
            if args.attack
            else None
        )
    except ValueError as err:
        cli.fail(log, str(err))
    source_cls = sources.load(args.source[0])
    source = source_cls(args.source[1:], args)
    stop = cli.stop_event()
    bus_cfg = bus_config_from_args(args)
    with Bus(bus_cfg) as bus:
        bus.signer = signing.signer_for(args.signing_key, bus_cfg.secure, log, "CPMs")
        senders = Senders(bus, args, link_cfg, log)
        sender, link = senders.main, senders.main.link
        source.start(sources.SourceContext(bus, args.scenario, args.station_id, stop, log))
        log.info(
            "publishing on %s from source %s: %.1f Hz, delay %.0f±%.0f ms, loss %.3f",
            sender.key,
            source.name,
            link_cfg.rate_hz,
            link_cfg.delay_ms,
            link_cfg.jitter_ms,
            link_cfg.loss,
        )
        if attack:
            log.warning("MISBEHAVING on purpose: attack %s %s (seeded)", attack.name, attack.params)
        t_start = last_status = time.monotonic()
        try:
            while not stop.is_set():
                now = time.monotonic()
                if args.duration and now - t_start >= args.duration:
                    break
                if now - last_status >= args.status_every:
                    last_status = now
                    s = link.stats
                    log.info(
                        "generated=%d sent=%d dropped=%d in_flight=%d | %s",
                        s.submitted,
                        s.sent,
                        s.dropped,
                        link.pending(),
                        source.status(),
                    )
                if source.finished:
                    log.info("source finished")
                    break
                view = source.next_view(timeout=0.1)
                if view is None:
                    continue
                for v in attack.apply(view) if attack else [view]:
                    senders.get(v.station_id).offer(v)
        finally:
            senders.close()
            source.close()
            s = link.stats
            log.info(
                "stopped: generated=%d sent=%d dropped=%d send_errors=%d", s.submitted, s.sent, s.dropped, s.send_errors
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
