"""How a process joins the bus: the typed bus flags every entry point shares (BusConfig,
``--mode/--connect/--listen/--config/--secure/...``) and the Zenoh config built from them.

One place decides how links behave for every process: our defaults fill only what a
deployment's JSON5 file leaves unset, and connect endpoints are retried, never tried once.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any, Literal

import json5
import zenoh
from pydantic import BaseModel, ConfigDict, Field

from . import secure

Mode = Literal["peer", "client", "router"]


class BusConfig(BaseModel):
    """How a process joins the bus. Same for every entry point."""

    model_config = ConfigDict(extra="forbid")

    mode: Mode = "peer"
    connect: list[str] = Field(default_factory=list)
    listen: list[str] = Field(default_factory=list)
    config_file: Path | None = Field(None, description="Zenoh JSON5 config; flags override it")
    lease_ms: int = Field(1000, ge=100, le=60000, description="link lease: how fast a dead peer is noticed")
    multicast: bool | None = Field(None, description="multicast scouting; default: on only when no endpoint is given")
    secure: Path | None = Field(
        None,
        description="directory with ca.pem, cert.pem, key.pem: TLS with mutual authentication (see cp_schemas.secure)",
    )
    verify_names: bool = Field(True, description="with secure: the peer certificate must name the host connected to")


def add_bus_arguments(parser: argparse.ArgumentParser, default_mode: Mode = "peer") -> None:
    """The common Zenoh flags, identical in every cp-* command."""
    g = parser.add_argument_group("bus (Zenoh)")
    g.add_argument(
        "--mode",
        choices=["peer", "client", "router"],
        default=default_mode,
        help=f"Zenoh session mode (default: {default_mode})",
    )
    g.add_argument(
        "--connect",
        "-e",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument(
        "--listen",
        "-l",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    g.add_argument(
        "--config",
        "-c",
        type=Path,
        default=None,
        metavar="FILE",
        help="Zenoh JSON5 configuration file (flags above override it)",
    )
    g.add_argument(
        "--lease-ms",
        type=int,
        default=1000,
        help="link lease in ms: a dead peer is noticed after about this long (default 1000)",
    )
    g.add_argument(
        "--no-multicast",
        dest="multicast",
        action="store_const",
        const=False,
        default=None,
        help="disable multicast scouting (it is on only when no endpoint is given)",
    )
    g.add_argument(
        "--secure",
        type=Path,
        default=None,
        metavar="DIR",
        help="lock the bus: TLS with mutual authentication using DIR/ca.pem, DIR/cert.pem, "
        "DIR/key.pem (deploy/secure/make-certs.sh makes them); endpoints must be tls/...",
    )


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    return BusConfig(
        mode=args.mode,
        connect=args.connect,
        listen=args.listen,
        config_file=args.config,
        lease_ms=args.lease_ms,
        multicast=args.multicast,
        secure=getattr(args, "secure", None),
    )


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """Build a zenoh.Config: the JSON5 file first, then our flags on top. Our defaults (link
    retry, multicast) fill only what the file leaves unset: a file's own choice is kept."""
    file_doc: dict[str, Any] = {}
    if cfg.config_file is not None:
        path = Path(cfg.config_file)
        if not path.is_file():
            raise FileNotFoundError(f"Zenoh config file not found: {path}")
        file_doc = json5.loads(path.read_text())  # fail early with a clear JSON5 error
        zc = zenoh.Config.from_file(str(path))
    else:
        zc = zenoh.Config()

    def default(key: str, value: object) -> None:
        if _lookup(file_doc, key) is None:
            zc.insert_json5(key, json.dumps(value))

    zc.insert_json5("mode", json.dumps(cfg.mode))
    if cfg.connect:
        zc.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    if cfg.listen:
        zc.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    elif cfg.mode == "peer" and cfg.config_file is None:
        # a peer listens only when asked: by default on loopback (same-host peers find it by
        # scouting), never on every interface of a test-track network
        zc.insert_json5("listen/endpoints", json.dumps(["tls/127.0.0.1:0" if cfg.secure else "tcp/127.0.0.1:0"]))
    if cfg.secure is not None:
        secure.apply(zc, cfg.secure, list(cfg.connect) + list(cfg.listen), cfg.verify_names)
    if cfg.multicast is not None:
        zc.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast))
    else:
        default("scouting/multicast/enabled", not (cfg.connect or cfg.listen) and cfg.config_file is None)
    zc.insert_json5("transport/link/tx/lease", str(int(cfg.lease_ms)))
    # Keep retrying an endpoint that is down or restarting instead of giving up. The timeout
    # must not be 0: Zenoh then tries a router's or peer's connect endpoints once, at start-up,
    # and never again, so a router started before the one it links to never links. With -1
    # and no exit on failure, a client waits for its router, and a router or peer opens at
    # once and retries in the background.
    default("connect/timeout_ms", -1)
    default("connect/exit_on_failure", False)
    default("connect/retry", {"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2})
    return zc


def _lookup(doc: dict[str, Any], key: str) -> object:
    """The value at a Zenoh config path ("connect/timeout_ms") in a parsed JSON5 file, or None."""
    node: object = doc
    for part in key.split("/"):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def connect_endpoints(zc: zenoh.Config) -> list[str]:
    """The endpoints a Zenoh config connects to: a list, or a map from mode to list (Zenoh
    allows both), flattened."""
    value = json.loads(zc.get_json("connect/endpoints"))
    if isinstance(value, dict):
        return [e for per_mode in value.values() for e in per_mode]
    return list(value)


def route_zenoh_logs() -> None:
    """Zenoh's own log lines (link attempts, handshakes, lost leases) are off unless RUST_LOG
    is set, as in every Zenoh program: `RUST_LOG=zenoh=debug cp-router ...` then shows why a
    link does not come up. Idempotent."""
    if os.environ.get("RUST_LOG"):
        zenoh.try_init_log_from_env()  # type: ignore[no-untyped-call]
