"""How a process joins the bus: the typed bus flags every entry point shares (BusConfig,
``--bus.mode/--bus.connect/...``, short ``--mode/--connect/--listen``) and the Zenoh config built from them.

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

from . import config_tree, secure
from .errors import ConfigurationError

Mode = Literal["peer", "client", "router"]


class BusConfig(BaseModel):
    """How a process joins the Zenoh bus (the same section in every command)."""

    model_config = ConfigDict(extra="forbid")

    mode: Mode = Field("peer", description="Zenoh session mode", json_schema_extra={"cli_aliases": ["--mode"]})
    connect: list[str] = Field(
        default_factory=list,
        description="endpoint to connect to, e.g. tcp/127.0.0.1:7447",
        json_schema_extra={"cli_aliases": ["--connect", "-e"], "cli_metavar": "ENDPOINT"},
    )
    listen: list[str] = Field(
        default_factory=list,
        description="endpoint to listen on, e.g. tcp/0.0.0.0:7447",
        json_schema_extra={"cli_aliases": ["--listen", "-l"], "cli_metavar": "ENDPOINT"},
    )
    zenoh_config: Path | None = Field(
        None,
        description="Zenoh JSON5 configuration file (the settings above override it)",
        json_schema_extra={"cli_metavar": "ZENOH.json5"},
    )
    lease_ms: int = Field(
        1000,
        ge=100,
        le=60000,
        description="link lease in ms: a dead peer is noticed after about this long",
        json_schema_extra={"cli_aliases": ["--lease-ms"]},
    )
    multicast: bool | None = Field(
        None,
        description="multicast scouting (unset: on only when no endpoint is given)",
        json_schema_extra={"cli_aliases": ["--no-multicast"]},
    )
    secure: Path | None = Field(
        None,
        description="lock the bus: TLS with mutual authentication using DIR/ca.pem, DIR/cert.pem, DIR/key.pem "
        "(deploy/secure/make-certs.sh makes them); endpoints must be tls/...",
        json_schema_extra={"cli_aliases": ["--secure"], "cli_metavar": "DIR"},
    )
    verify_names: bool = Field(True, description="with secure: the peer certificate must name the host connected to")


class _WithBus(BaseModel):
    """The tree of a command that only joins the bus: its ``bus`` section (other sections of a
    shared ``--config`` file are another command's)."""

    model_config = ConfigDict(extra="ignore")

    bus: BusConfig = Field(default_factory=BusConfig)


def add_bus_arguments(parser: argparse.ArgumentParser, default_mode: Mode = "peer", files: bool = True) -> None:
    """The ``bus`` section's flags (``--bus.connect``, or ``--connect``, ...), identical in every
    command, and (``files``) ``--config FILE`` / ``--set PATH=VALUE``."""
    flags = config_tree.TreeFlags(_WithBus, ["bus"], _WithBus(bus=BusConfig(mode=default_mode)))
    flags.add_to(parser)
    if files:
        config_tree.add_file_arguments(parser)
    parser.set_defaults(bus_flags=flags, bus_default_mode=default_mode)


def bus_config_from_args(args: argparse.Namespace, tree: dict[str, Any] | None = None) -> BusConfig:
    """The bus section: the default mode, ``--config``'s ``bus`` table (or ``tree``, a tree the
    command has read already), the flags, then ``--set bus.*``."""
    stray = [s for s in getattr(args, "settings", []) if not s.startswith("bus.")]
    if stray:
        raise ConfigurationError(f"--set {stray[0]}: this command's settings are the bus section only (bus.*)")
    if tree is None:
        tree = config_tree.load_file(args.config) if getattr(args, "config", None) is not None else {}
    layers = [
        {"bus": {"mode": args.bus_default_mode}},
        {"bus": tree.get("bus", {})},
        args.bus_flags.overrides(args),
        config_tree.parse_sets([s for s in getattr(args, "settings", []) if s.startswith("bus.")]),
    ]
    return config_tree.build(_WithBus, config_tree.merge(*layers)).bus


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """Build a zenoh.Config: the JSON5 file first, then our flags on top. Our defaults (link
    retry, multicast) fill only what the file leaves unset: a file's own choice is kept."""
    file_doc: dict[str, Any] = {}
    if cfg.zenoh_config is not None:
        path = Path(cfg.zenoh_config)
        if not path.is_file():
            raise FileNotFoundError(f"Zenoh config file not found: {path}")
        file_doc = json5.loads(path.read_text())  # fail early with a clear JSON5 error
        zc = zenoh.Config.from_file(str(path))
    else:
        zc = zenoh.Config()

    def default(key: str, value: object) -> None:
        if _lookup(file_doc, key) is None:
            zc.insert_json5(key, json.dumps(value))

    mode = secure.locked_mode(cfg.mode, cfg.connect, cfg.listen) if cfg.secure is not None else cfg.mode
    zc.insert_json5("mode", json.dumps(mode))
    if cfg.connect:
        zc.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    if cfg.listen:
        zc.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    elif mode == "client" and cfg.secure is not None:
        zc.insert_json5("listen/endpoints", "[]")  # not even a config file's: only the router listens
    elif mode == "peer" and cfg.zenoh_config is None:
        # a peer listens only when asked: by default on loopback (same-host peers find it by
        # scouting), never on every interface of a test-track network
        zc.insert_json5("listen/endpoints", json.dumps(["tls/127.0.0.1:0" if cfg.secure else "tcp/127.0.0.1:0"]))
    if cfg.secure is not None:
        secure.apply(zc, cfg.secure, list(cfg.connect) + list(cfg.listen), cfg.verify_names)
    if cfg.secure is not None and mode == "client":
        zc.insert_json5("scouting/multicast/enabled", "false")  # its router by name, never one that answers
    elif cfg.multicast is not None:
        zc.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast))
    else:
        default("scouting/multicast/enabled", not (cfg.connect or cfg.listen) and cfg.zenoh_config is None)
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
