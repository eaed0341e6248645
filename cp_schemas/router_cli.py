"""cp-router: a Zenoh router (eclipse-zenoh in router mode) for a cp-hybrid run."""

from __future__ import annotations

import logging
import time

from . import cli, secure
from .bus import Bus, bus_config_from_args
from .errors import Interrupted, Unavailable


@cli.entry_point("cp-router")
def main(argv: list[str] | None = None) -> int:
    p = cli.parser(
        "cp-router",
        "Run a Zenoh router that agents, simulator, fusion and recorder "
        "connect to. Without --listen it listens on loopback only, tcp/127.0.0.1:7447 "
        "(tls/127.0.0.1:7447 with --secure): name the interface to serve a network.",
        bus_mode="router",
    )
    p.add_argument("--status-every", type=float, default=10.0, help="seconds between status lines (0: never)")
    p.add_argument(
        "--acl-agents",
        default=None,
        metavar="IDS",
        help="with --secure: access control for agents IDS (e.g. 1-6): agent-<id> may publish only "
        "its own cpm/view keys, fusion-<region> only its grids, sim the truth, clock, views and map "
        "frame, etsi-bridge its OBU stations' CPMs (--acl-bridge), replay any key, recorder and listen "
        "read all",
    )
    p.add_argument(
        "--acl-regions", default="main", metavar="NAMES", help="fusion regions for --acl-agents (e.g. west,east)"
    )
    p.add_argument(
        "--acl-bridge",
        default="",
        metavar="IDS",
        help="with --acl-agents: the OBU stations cp-etsi-bridge (certificate etsi-bridge) may publish "
        "CPMs for (e.g. 900-905); without it the bridge only receives (its downlink) and reads the map frame",
    )
    args = p.parse_args(argv)
    log = cli.setup_logging(args.log_level, "cp-router")
    bus_cfg = bus_config_from_args(args)
    if bus_cfg.mode != "router":
        cli.fail(log, "cp-router only runs in --mode router")
    if not bus_cfg.listen and bus_cfg.zenoh_config is None:
        bus_cfg.listen = ["tls/127.0.0.1:7447" if bus_cfg.secure else "tcp/127.0.0.1:7447"]
    if args.acl_agents and not bus_cfg.secure:
        cli.fail(log, "--acl-agents needs --secure (rules match certificate names)")
    try:
        rules = (
            secure.acl(
                args.scenario,
                secure.parse_ids(args.acl_agents),
                args.acl_regions.split(","),
                secure.parse_ids(args.acl_bridge),
            )
            if args.acl_agents
            else None
        )
    except ValueError:
        cli.fail(
            log, f"--acl-agents/--acl-bridge want station ids like 1,2,5-8, got {args.acl_agents!r}/{args.acl_bridge!r}"
        )
    stop = cli.stop_event()
    try:
        bus = Bus(bus_cfg, access_control=rules)
    except Interrupted:
        raise
    except Exception as err:
        raise Unavailable(f"could not start router on {bus_cfg.listen}: {err}") from err
    with bus:
        watch = bus.watch_alive(args.scenario)
        bus.declare_alive(args.scenario, "router", str(bus.session.zid())[:16])
        log.info("router %s listening on %s (scenario %s)", bus.session.zid(), bus_cfg.listen, args.scenario)
        last = time.monotonic()
        while not stop.is_set():
            ev = watch.get(timeout=0.5)
            if ev is not None:
                log.info("%s %s/%s", "join" if ev.alive else "gone", ev.role, ev.ident)
            if args.status_every and time.monotonic() - last >= args.status_every:
                last = time.monotonic()
                log_status(log, bus, len(watch.alive))
    log.info("router stopped")
    return 0


def log_status(log: logging.Logger, bus: Bus, live: int) -> None:
    """One status line; a warning while none of the routers this one connects to is linked, so
    a mesh that never formed (a wrong address, a firewall) is loud, not a quiet "0 routers"."""
    info = bus.session.info
    routers, peers = len(list(info.routers_zid())), len(list(info.peers_zid()))
    log.info("status: %d routers, %d peers, %d live processes", routers, peers, live)
    if bus.connect_endpoints and routers + peers == 0:
        log.warning(
            "not linked to %s: still retrying; check the address and that the router there is up "
            "(RUST_LOG=zenoh=debug shows each attempt)",
            ", ".join(bus.connect_endpoints),
        )


if __name__ == "__main__":
    raise SystemExit(main())
