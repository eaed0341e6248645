"""Two meshed cp-routers on loopback, as deploy/routers/router-b.json5 wires them: router B
connects to router A. B starts first and must say loudly that its link is down, link once A is
up, and link again after A restarts; data published behind A must reach a subscriber behind B."""

from __future__ import annotations

import json
import time

from conftest import console, free_port, wait_port

from cp_schemas.bus import Bus, BusConfig

WARNING = "not linked to"


def _crosses(pub: Bus, inbox, key: str, timeout: float = 15.0) -> bool:
    """Publish behind A until one sample arrives behind B (the mesh may still be forming)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pub.publish(key, b"x")
        if inbox.get(timeout=0.2) is not None:
            return True
    return False


def _start_a(procs, port_a: int):
    p = procs.start(console("cp-router"), "--listen", f"tcp/127.0.0.1:{port_a}", name="router-a")
    wait_port(port_a)
    return p


def test_router_b_warns_while_router_a_is_away_and_relinks_after_a_restart(procs):
    port_a, port_b = free_port(), free_port()
    a_ep = f"tcp/127.0.0.1:{port_a}"
    b = procs.start(
        console("cp-router"),
        *("--listen", f"tcp/127.0.0.1:{port_b}", "--connect", a_ep, "--status-every", "0.3"),
        name="router-b",
    )
    wait_port(port_b)
    procs.wait_output(b, f"{WARNING} {a_ep}", 10)

    a = _start_a(procs, port_a)
    procs.wait_output(b, "status: 1 routers", 15)
    sub = Bus(BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{port_b}"]))
    pub = Bus(BusConfig(mode="client", connect=[a_ep]))
    try:
        inbox = sub.subscribe("cp/mesh/**", decode=False)
        assert _crosses(pub, inbox, "cp/mesh/x"), "nothing published behind A reached B"
        warnings_when_linked = procs.output(b).count(WARNING)
        time.sleep(1.0)  # three status lines
        assert procs.output(b).count(WARNING) == warnings_when_linked, "warned while linked"

        a.terminate()
        a.wait(timeout=10)
        procs.wait_output(b, lambda out: out.count(WARNING) > warnings_when_linked, 10)
        _start_a(procs, port_a)
        assert _crosses(pub, inbox, "cp/mesh/y", timeout=30), "B did not relink after A restarted"
    finally:
        pub.close()
        sub.close()


def test_a_peer_started_before_its_router_links_when_the_router_comes_up(procs):
    """Every CLI defaults to --mode peer; one started with --connect before the router is up
    (a vehicle that boots first) must link once the router listens, not try once and give up."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    peer = Bus(BusConfig(mode="peer", connect=[ep]))
    try:
        time.sleep(1.5)  # several of the peer's attempts fail before the router exists
        _start_a(procs, port)
        sub = Bus(BusConfig(mode="client", connect=[ep]))
        try:
            inbox = sub.subscribe("cp/late/**", decode=False)
            assert _crosses(peer, inbox, "cp/late/x"), "the peer never linked to the router started after it"
        finally:
            sub.close()
    finally:
        peer.close()


def test_a_config_files_own_link_settings_are_kept_and_ours_fill_the_rest(tmp_path):
    """A deployment's JSON5 file wins over our defaults: its own timeout and retry settings reach
    Zenoh as written; where a file is silent, the defaults keep retrying (never timeout 0)."""
    from cp_schemas.bus import zenoh_config

    own = tmp_path / "own.json5"
    own.write_text('{ mode: "router", connect: { timeout_ms: 5000, retry: { period_init_ms: 700 } } }')
    zc = zenoh_config(BusConfig(mode="router", zenoh_config=own))
    assert zc.get_json("connect/timeout_ms") == "5000"
    assert json.loads(zc.get_json("connect/retry"))["period_init_ms"] == 700
    assert zc.get_json("connect/exit_on_failure") == "false"
    for mode in ("peer", "router", "client"):
        assert zenoh_config(BusConfig(mode=mode, connect=["tcp/127.0.0.1:1"])).get_json("connect/timeout_ms") == "-1"
