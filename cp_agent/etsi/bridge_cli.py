"""cp-etsi-bridge: a real on-board unit (OBU) in the loop, speaking ETSI CPMs in UPER over UDP.

    cp-etsi-bridge --asn1-dir ~/etsi-asn1 --obu-listen 4401 --obu-send 192.168.1.20:4400

--obu-listen PORT: UPER CPMs the OBU received over the air, one per datagram, become CPMs on
cp/<s>/cpm/<station> (source REAL) for cp-fusion. --obu-send HOST:PORT: the virtual agents' CPMs
go out as UPER datagrams of at most --max-bytes (1398: GeoNetworking's SDU), by ETSI's object
inclusion rules and message segmentation, for the OBU to transmit. The map origin comes from
cp/<s>/map (cp-sim publishes it) unless --origin is given.
"""

from __future__ import annotations

import time

from cp_schemas import cli, map_service, mapframe
from cp_schemas.bus import Bus, bus_config_from_args
from cp_schemas.errors import Unavailable
from cp_schemas.etsi import asn1
from cp_schemas.etsi.codec import MAX_SDU, MAX_SEGMENTS, EtsiCodec
from cp_schemas.etsi.convert import GeoContext

from .bridge import DownlinkToObu, UplinkFromObu


def build_parser():
    p = cli.parser("cp-etsi-bridge", __doc__.split("\n\n")[0])
    p.add_argument(
        "--asn1-dir",
        default=None,
        help=f"directory with ETSI's CPM ASN.1 (TS 103 324 V2.1.1 + CDD); default ${asn1.ENV}",
    )
    p.add_argument(
        "--obu-listen",
        type=int,
        default=None,
        metavar="PORT",
        help="UDP port where the OBU delivers received UPER CPMs (one per datagram)",
    )
    p.add_argument("--bind", default="127.0.0.1", help="address for --obu-listen (0.0.0.0 only on a trusted network)")
    p.add_argument(
        "--obu-send",
        default=None,
        metavar="HOST:PORT",
        help="send the virtual agents' CPMs as UPER datagrams to this address",
    )
    p.add_argument(
        "--stations",
        default=None,
        metavar="ID,ID",
        help="--obu-send: only these station ids (default: every virtual agent)",
    )
    p.add_argument(
        "--origin",
        default=None,
        metavar="LAT,LON[,ALT]",
        help="map origin (default: the retained cp/<s>/map message); stamps are then taken as UTC",
    )
    p.add_argument("--map-timeout", type=float, default=10.0, help="seconds to wait for cp/<s>/map")
    p.add_argument("--max-bytes", type=int, default=MAX_SDU, help="largest datagram sent (ETSI GN SDU: 1398)")
    p.add_argument("--max-segments", type=int, default=MAX_SEGMENTS, help="segments per CPM (ETSI: up to 8)")
    p.add_argument(
        "--no-etsi-rules",
        action="store_true",
        help="--obu-send: every object in every CPM (no inclusion rules; segmentation still applies)",
    )
    p.add_argument(
        "--uper-codec",
        choices=("fast", "asn1tools"),
        default="fast",
        help="fast: code generated from the ASN.1 (byte-identical; shapes outside it go through asn1tools, "
        "counted on the status line); asn1tools: asn1tools for every CPM",
    )
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: run on)")
    p.add_argument("--status-every", type=float, default=5.0, help="seconds between status lines")
    return p


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--obu-send wants HOST:PORT, got {text!r}")
    return host.strip("[]"), int(port)


@cli.entry_point("cp-etsi-bridge")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = cli.setup_logging(args.log_level, "cp-etsi-bridge")
    if args.obu_listen is None and args.obu_send is None:
        cli.fail(log, "nothing to bridge: give --obu-listen PORT and/or --obu-send HOST:PORT")
    if not 100 <= args.max_bytes <= 65535 or not 1 <= args.max_segments <= MAX_SEGMENTS:
        cli.fail(log, f"--max-bytes must be 100..65535 and --max-segments 1..{MAX_SEGMENTS}")
    spec = asn1.load(args.asn1_dir)  # Asn1Missing: exit 4 with the flag to give
    try:
        send_to = _address(args.obu_send) if args.obu_send else None
        stations = {int(s) for s in args.stations.split(",")} if args.stations else None
        frame = mapframe.resolve(args.scenario, None, args.origin) if args.origin else None
    except ValueError as e:
        cli.fail(log, str(e).splitlines()[0])
    stop = cli.stop_event()
    with Bus(bus_config_from_args(args)) as bus:
        if frame is None:
            frame = map_service.fetch(bus, args.scenario, timeout_s=args.map_timeout)
            if frame is None:
                raise Unavailable(
                    f"no map origin: nothing on cp/{args.scenario}/map after {args.map_timeout:g} s "
                    "(start cp-sim, or pass --origin LAT,LON[,ALT])"
                )
        etsi = EtsiCodec(spec, GeoContext.from_frame(frame), max_bytes=args.max_bytes, fast=args.uper_codec == "fast")
        bus.declare_alive(args.scenario, "etsi-bridge", "0")
        parts: list[tuple[str, UplinkFromObu | DownlinkToObu]] = []
        up: UplinkFromObu | None = None
        try:
            if args.obu_listen is not None:
                up = UplinkFromObu(bus, args.scenario, etsi, args.bind, args.obu_listen, log)
                parts.append(("from OBU", up))
            if send_to is not None:
                parts.append(
                    (
                        "to OBU",
                        DownlinkToObu(
                            bus,
                            args.scenario,
                            etsi,
                            send_to,
                            log,
                            etsi_rules=not args.no_etsi_rules,
                            max_segments=args.max_segments,
                            stations=stations,
                        ),
                    )
                )
        except OSError as e:
            raise Unavailable(f"cannot open the OBU socket: {e}") from None
        for _, part in parts:
            part.start()
        log.info(
            "bridging %s, origin %s (%s)%s%s",
            args.scenario,
            frame.origin.as_text(),
            frame.origin_source,
            f", from OBU on udp {args.bind}:{up.port}" if up is not None else "",
            f", to OBU at udp {args.obu_send} (<= {args.max_bytes} B)" if send_to else "",
        )
        t0 = last = time.monotonic()
        try:
            while not stop.wait(0.2):
                now = time.monotonic()
                if args.duration and now - t0 >= args.duration:
                    break
                if now - last >= args.status_every:
                    last = now
                    for name, part in parts:
                        log.info("%s: %s", name, part.counts.line())
                    log.info("UPER codec: %s", etsi.stats.line())
        finally:
            for name, part in parts:
                part.close()
                log.info("stopped, %s: %s", name, part.counts.line())
            log.info("stopped, UPER codec: %s", etsi.stats.line())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
