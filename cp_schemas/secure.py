"""A locked bus: Zenoh TLS with mutual authentication, and the router's access-control rules.

``--secure DIR`` (every cp-* command) points at one process's credentials, as written by
``deploy/secure/make-certs.sh``: ``DIR/ca.pem`` (the run's certificate authority),
``DIR/cert.pem`` and ``DIR/key.pem`` (this process, common name = its identity). With it the
session speaks only TLS, proves its identity and checks the other side's (mTLS); a process
without a certificate signed by the CA cannot connect at all.

``acl(...)`` builds the router's ``access_control`` section, default deny, matching subjects by
certificate common name:

* ``agent-<id>``: may publish only ``cpm/<id>`` and ``view/<id>`` and its own liveliness token,
  and receive its own view, real-vehicle input and the clock;
* ``fusion-<region>``: may publish only that region's grid, uncertainty map and report;
* ``sim``: ground truth, truth grid, clock, views and the map frame (``map``, which it also
  serves to late joiners' queries);
* ``etsi-bridge``: the CPMs (and liveliness) of the OBU stations it speaks for
  (``--acl-bridge IDS``) and its own token; it receives every CPM (the downlink), the clock and
  the map frame, and may query it;
* ``replay``: publishes every key of the scenario (a log holds everyone's messages: keep that
  certificate for test benches) and its token;
* ``recorder`` and ``listen``: read everything, publish nothing but their tokens.

Each identity may declare only its own liveliness token (``alive/<role>/...`` of its role, an
agent only ``alive/agent/<id>``): watching presence lets it hear others' tokens, never declare
them. And no process but the router accepts a link on a locked bus (``locked_mode``): the
router's rules are then the only door.

``cp-router --secure DIR --acl-agents 1,2,3`` installs it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import zenoh

from .errors import ConfigurationError

FILES = ("ca.pem", "cert.pem", "key.pem")
ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]


class SecureConfigError(ConfigurationError):
    """--secure DIR is missing a file, or endpoints are not TLS."""


def check_dir(secure_dir: Path) -> dict[str, str]:
    missing = [f for f in FILES if not (Path(secure_dir) / f).is_file()]
    if missing:
        raise SecureConfigError(
            f"--secure {secure_dir}: missing {', '.join(missing)} (make them with deploy/secure/make-certs.sh)"
        )
    return {f: str((Path(secure_dir) / f).resolve()) for f in FILES}


def tls_section(secure_dir: Path, verify_name: bool = True) -> dict[str, object]:
    """``transport/link/tls`` for mutual authentication with the files of ``secure_dir``.
    ``verify_name`` False accepts a peer certificate for another host name (still signed by
    the CA, still mutual): for a probe that reaches a router by a container's address."""
    f = check_dir(secure_dir)
    return {
        "root_ca_certificate": f["ca.pem"],
        "enable_mtls": True,
        "verify_name_on_connect": verify_name,
        "listen_private_key": f["key.pem"],
        "listen_certificate": f["cert.pem"],
        "connect_private_key": f["key.pem"],
        "connect_certificate": f["cert.pem"],
    }


def check_endpoints(endpoints: list[str]) -> None:
    plain = [e for e in endpoints if not e.startswith("tls/")]
    if plain:
        raise SecureConfigError(f"with --secure every endpoint must be tls/HOST:PORT, not {', '.join(plain)}")


def apply(zc: zenoh.Config, secure_dir: Path, endpoints: list[str], verify_name: bool = True) -> None:
    """Insert the TLS settings into a ``zenoh.Config``; fail on non-TLS endpoints."""
    check_endpoints(endpoints)
    zc.insert_json5("transport/link/tls", json.dumps(tls_section(secure_dir, verify_name)))
    zc.insert_json5("transport/link/protocols", json.dumps(["tls"]))


def locked_mode(mode: str, connect: list[str], listen: list[str]) -> str:
    """The session mode on a locked bus: every process but the router is a client of the
    router it names. A peer would open a listener of its own and link to other peers by gossip,
    links the router's access control never sees: a holder of any certificate of the CA could
    publish through them under any key. So ``--mode peer`` becomes client, and a listener or a
    missing ``--connect`` is refused."""
    if mode == "router":
        return mode
    if listen:
        raise SecureConfigError(
            f"with --secure only cp-router listens (its access control governs every link): drop --listen {' '.join(listen)}"
        )
    if not connect:
        raise SecureConfigError("with --secure name the router: --connect tls/HOST:PORT")
    return "client"


def _rule(rid: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rid, "permission": "allow", "messages": messages, "flows": flows, "key_exprs": key_exprs}


def _identity(
    ident: str,
    send: list[str],
    receive: list[str],
    tokens: list[str],
    watch: list[str],
    serve: tuple[str, ...] = (),
    ask: tuple[str, ...] = (),
) -> list[dict[str, Any]]:
    """Rules for one identity: what it may put (ingress at the router) and receive (egress);
    ``serve``: keys it answers queries on (a queryable); ``ask``: keys it may query."""
    return [
        _rule(f"{ident}/serve", ["declare_queryable", "reply"], ["ingress"], list(serve)),
        _rule(f"{ident}/serve-queries", ["query"], ["egress"], list(serve)),
        _rule(f"{ident}/ask", ["query"], ["ingress"], list(ask)),
        _rule(f"{ident}/answers", ["reply", "declare_queryable"], ["egress"], list(ask)),
        _rule(f"{ident}/send", ["put", "delete"], ["ingress"], send),
        _rule(f"{ident}/receive", ["put", "delete"], ["egress"], receive),
        # that someone subscribes is no secret, and a publisher must learn of subscribers whose
        # key expressions are wider than its key (cp/<s>/cpm/*), or it sends nothing
        _rule(f"{ident}/interest", ["declare_subscriber"], ["egress"], ["cp/**"]),
        _rule(f"{ident}/subscribe", ["declare_subscriber"], ["ingress"], receive),
        _rule(f"{ident}/token", ["liveliness_token"], ["ingress"], tokens),
        # watching presence: it may ask (subscribe, query) and hear tokens and replies, but never
        # declare a token there: the ``token`` rule alone names the keys it may declare (a
        # recorder declaring alive/agent/<id> would admit a forged station at fusion)
        _rule(f"{ident}/watch", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"], watch),
        _rule(
            f"{ident}/watch-see",
            ["declare_liveliness_subscriber", "liveliness_query", "liveliness_token", "reply"],
            ["egress"],
            watch,
        ),
    ]


def acl(
    scenario: str, agents: list[int], regions: list[str] | None = None, bridge_stations: list[int] | None = None
) -> dict[str, Any]:
    """The router's ``access_control`` section for one scenario's processes (module doc)."""
    s = f"cp/{scenario}"
    regions = regions or ["main"]
    alive = f"{s}/alive/**"
    frame = f"{s}/map"
    who: dict[str, list[dict[str, Any]]] = {}
    for a in agents:
        who[f"agent-{a}"] = _identity(
            f"agent-{a}",
            [f"{s}/cpm/{a}", f"{s}/cpm/{a}/*", f"{s}/view/{a}"],
            [f"{s}/view/{a}", f"{s}/clock", f"{s}/real/{a}"],
            [f"{s}/alive/agent/{a}"],
            [],
        )
    for r in regions:
        who[f"fusion-{r}"] = _identity(
            f"fusion-{r}",
            [f"{s}/grid/{r}", f"{s}/uncertainty/{r}", f"{s}/reliability/{r}"],
            [f"{s}/cpm/**", f"{s}/clock", f"{s}/truth", f"{s}/grid/*"],
            [f"{s}/alive/fusion/{r}"],
            [alive],
        )
    who["sim"] = _identity(
        "sim",
        [f"{s}/truth", f"{s}/truthgrid", f"{s}/clock", f"{s}/view/*", frame],
        [f"{s}/cpm/**"],
        [f"{s}/alive/sim/*"],
        [alive],
        serve=(frame,),
    )
    obu = bridge_stations or []
    who["etsi-bridge"] = _identity(
        "etsi-bridge",
        [k for i in obu for k in (f"{s}/cpm/{i}", f"{s}/cpm/{i}/*")],
        [f"{s}/cpm/**", f"{s}/clock", frame],
        [f"{s}/alive/etsi-bridge/*", *(f"{s}/alive/agent/{i}" for i in obu)],
        [alive],
        ask=(frame,),
    )
    who["replay"] = _identity("replay", [f"{s}/**"], [], [f"{s}/alive/replay/*"], [alive])
    for reader in ("recorder", "listen"):
        who[reader] = _identity(reader, [], ["cp/**"], [f"{s}/alive/{reader}/*"], [alive], ask=(frame,))
    rules = [r for rs in who.values() for r in rs if r["key_exprs"]]
    subjects = [{"id": ident, "cert_common_names": [ident]} for ident in who]
    policies = [
        {"id": f"{ident}-policy", "subjects": [ident], "rules": [r["id"] for r in rs if r["key_exprs"]]}
        for ident, rs in who.items()
    ]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def parse_ids(spec: str) -> list[int]:
    """``1,2,5-8`` -> [1, 2, 5, 6, 7, 8]."""
    out: list[int] = []
    for part in filter(None, (p.strip() for p in spec.split(","))):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out
