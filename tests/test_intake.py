"""The fusion server's intake when it is behind: of one station's waiting CPMs the step fuses the
newest, the older ones are counted as superseded (not decoded), input that fails is still
counted by reason, and a too-old stamp on a held station's key is refused before full validation. A real server object
on a real Zenoh session; its loop is driven by hand so the backlog is certain."""

from __future__ import annotations

import logging
import time

from helpers.hostile import cpm_at

from cp_fusion_server.admission import FUTURE, TOO_OLD
from cp_fusion_server.config import ServerConfig
from cp_fusion_server.server import FusionServer
from cp_schemas import codec, keys, models


def _wait_queued(server: FusionServer, n: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while server.cpms.qsize() < n:
        assert time.monotonic() < deadline, f"{server.cpms.qsize()} of {n} CPMs arrived"
        time.sleep(0.01)


def test_a_backlog_of_one_station_yields_its_newest_cpm_and_a_superseded_count(bus):
    scen = "backlog"
    grids = bus.subscribe(keys.grid(scen, "main"), maxsize=10)
    server = FusionServer(
        ServerConfig(scenario=scen, region={"grid_size": 32}, admission={"admit": "any"}), bus, logging.getLogger("t")
    )
    now = time.time_ns()
    bus.publish(keys.cpm(scen, 8), cpm_at(8, 1, now), large=False)  # station 8 is held from here on
    _wait_queued(server, 1)
    server.intake(budget_s=5.0)
    key = keys.cpm(scen, 7)
    n = 20
    for seq in range(1, n + 1):  # 20 CPMs of station 7, 1 ms apart, all inside the age window
        bus.publish(key, cpm_at(7, seq, now - (n - seq) * 10**6), large=False)
    bus.publish(key, b'{"header": 7}', large=False)  # arrives last, fails validation: counted
    old = codec.encode(cpm_at(8, 2, now - 10 * 10**9))[:-1]  # 10 s old, truncated: refused from its stamp
    bus.publish(keys.cpm(scen, 8), old, large=False)
    # old and invalid on the key of a station not held: validated first, counted for what is wrong
    bad = b'{"header":{"protocol_version":99,"station_id":9,"generation_time_ns":1,"seq":1},"originating_vehicle":{}}'
    bus.publish(keys.cpm(scen, 9), bad, large=False)
    _wait_queued(server, n + 3)
    server.intake(budget_s=5.0)
    server.step()
    h = server.health
    assert h.received == 1 + n + 3
    assert h.superseded == n - 1 and h.accepted == 2, h
    assert h.rejected == {"wrong_type:header": 1, TOO_OLD: 1, "wrong_version:header.protocol_version": 1}, h.rejected
    assert h.duplicates == 0 and h.out_of_order == 0 and h.stale == 0
    r = grids.get(timeout=5)
    assert r is not None and isinstance(r.msg, models.FusedGrid), r
    named = [(i.station_id, i.seq) for i in r.msg.header.inputs]
    assert named == [(7, n), (8, 1)], named  # the grid names station 7's newest CPM, the one it fused


def test_a_future_stamped_cpm_in_a_backlog_is_refused_by_name_not_counted_as_superseded(bus):
    """A CPM stamped an hour ahead, queued before an honest one of its station, is not fused
    (the honest one is newer by arrival) and is counted as a future stamp: users see the attack."""
    scen = "backlogfuture"
    server = FusionServer(
        ServerConfig(scenario=scen, region={"grid_size": 32}, admission={"admit": "any"}), bus, logging.getLogger("t")
    )
    now = time.time_ns()
    key = keys.cpm(scen, 5)
    bus.publish(key, cpm_at(5, 1, now - 2 * 10**6), large=False)
    bus.publish(key, cpm_at(5, 2, now + 3600 * 10**9), large=False)  # future-stamped, on station 5's key
    bus.publish(key, cpm_at(5, 3, now), large=False)
    _wait_queued(server, 3)
    server.intake(budget_s=5.0)
    h = server.health
    assert h.received == 3 and h.accepted == 1 and h.superseded == 1, h
    assert h.rejected == {FUTURE: 1}, h.rejected
    assert server.agents[5].latest is not None and server.agents[5].latest.header.seq == 3


def test_a_cheap_stamp_hint_reads_what_our_encoder_writes_and_nothing_else():
    c = cpm_at(3, 9, 1_700_000_000_123_456_789)
    assert codec.stamp_hint(codec.encode(c)) == 1_700_000_000_123_456_789
    assert codec.stamp_hint(b'{"objects":[], "header":{"generation_time_ns":1}}') is None
    assert codec.stamp_hint(b'{"header":{"x":{"generation_time_ns":1}}}') is None
    assert codec.stamp_hint(b"") is None
