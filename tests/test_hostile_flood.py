"""Back-pressure with accounting, against a real cp-fusion on a real router: floods from another
process (garbage, valid CPMs of invented stations, 1 MiB payloads) neither stop the grids nor
starve an honest station, every message is either handled or counted as dropped by cause, and
the honest station's liveliness survives the local overload (Why 3, a few seconds of it)."""

from __future__ import annotations

import os
import re
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, console
from helpers.hostile import HonestAgent, Outputs, assert_grids_flow, start_fusion

from cp_schemas import keys, models

HERE = os.path.dirname(__file__)
FLOOD_S = 2.0


def _flood(procs, router: str, prefix: str, kind: str, *extra: str):
    env = {"PYTHONPATH": f"{HERE}{os.pathsep}{ROOT}"}
    return procs.start(
        sys.executable, "-m", "helpers.flood", router, prefix, kind, str(FLOOD_S), *extra, name=f"flood-{kind}", env=env
    )


def _peak_rss_mb(pid: int) -> float:
    status = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"VmHWM:\s+(\d+) kB", status).group(1)) / 1024


def _sent(procs, p) -> int:
    deadline = time.monotonic() + 60
    while (m := re.search(r"sent (\d+)", procs.output(p))) is None:
        assert p.poll() is None and time.monotonic() < deadline, procs.output(p)
        time.sleep(0.05)
    return int(m.group(1))


def _accounts(h: models.InputHealth, base: models.InputHealth) -> dict[str, tuple[int, int]]:
    """Each rejection label and drop cause counted since ``base``, as (on other keys: the
    flood's, on the keys of stations fusion holds: the honest station's)."""
    rows = {}
    for kind in ("rejected", "dropped"):
        total, held = getattr(h, kind), getattr(h, f"{kind}_held")
        total0, held0 = getattr(base, kind), getattr(base, f"{kind}_held")
        for k in sorted(set(total) | set(held)):
            on_held = held.get(k, 0) - held0.get(k, 0)
            rows[f"{kind} {k}"] = (total.get(k, 0) - total0.get(k, 0) - on_held, on_held)
    return rows


def _table(rows: dict[str, tuple[int, int]]) -> str:
    return "\n".join(f"  {name}: flood {f}, honest station {h}" for name, (f, h) in rows.items())


# (kind, stations, rate/s (0: as fast as the machine goes), the rejection labels flood messages get)
CASES = [
    ("valid", 200, 10000, {"no_liveliness:header.station_id", "too_old:header.generation_time_ns"}),
    ("big", 1, 20, set()),
    ("invalid", 50, 0, {"missing_field:header.generation_time_ns"}),
]


@pytest.mark.parametrize("kind, n_keys, rate, labels", CASES, ids=["invented-10k", "10MiB-20", "garbage-max"])
def test_flood_neither_stops_grids_nor_starves_an_honest_station(router, bus, procs, kind, n_keys, rate, labels):
    scen = f"flood{kind}{rate}"
    fusion = start_fusion(procs, console, router, scen)
    out = Outputs(bus, scen)
    agent = HonestAgent(bus, scen, 1).start()
    out.wait_grids(5)
    # from the first report that fuses it, fusion holds the honest station: what comes on other
    # keys from then on is the flood's (valid CPMs delayed past --max-age-ms are too_old on either)
    out.wait_report(lambda r: 1 in r.header.agents, "fusion never fused the honest station")
    base = out.report_msgs[-1].inputs
    prefix = f"cp/{scen}/cpm/" if n_keys > 1 else keys.cpm(scen, 9000)
    flood = _flood(procs, router, prefix, kind, *(["--keys", str(n_keys)] if n_keys > 1 else []), "--rate", str(rate))
    t0, t1 = out.collect(FLOOD_S + 1.0)
    sent = _sent(procs, flood)

    # fusion has worked off its queue: no rejection or drop of any cause for 5 reports (on a
    # loaded machine the flood still trickles in from the router for tens of seconds)
    health = out.settled_health(lambda h: sum(h.rejected.values()) + sum(h.dropped.values()), timeout=90.0)
    flood.terminate()
    out.collect(1.0)
    agent.stop()
    assert all(1 in g.header.agents for _, g in out.grid_msgs[-5:])  # and fuses the honest station again
    assert fusion.poll() is None, procs.output(fusion)
    during = [(t, g) for t, g in out.grid_msgs if t0 <= t <= t1]
    assert len(during) >= 0.5 * (t1 - t0) / 0.1, f"{len(during)} grids in {t1 - t0:.1f} s"
    assert_grids_flow(during)
    assert 1 not in health.agents_gone and "gone (liveliness lost)" not in procs.output(fusion)
    # every flood message is accounted for, exactly: rejected with its reason, or dropped by
    # cause, on the flood's own keys; and the honest station lost nothing to the drops
    rows = _accounts(health, base)
    flood_total = sum(f for f, _ in rows.values())
    assert flood_total == sent, f"the flood sent {sent}, fusion counted {flood_total} on its keys:\n{_table(rows)}"
    unexpected = {k for k, (f, _) in rows.items() if f and k.startswith("rejected ") and k[9:] not in labels}
    assert not unexpected, f"flood messages rejected for {unexpected}, expected only {labels}:\n{_table(rows)}"
    lost = {k: h for k, (_, h) in rows.items() if h and k.startswith("dropped ")}
    assert not lost, f"the honest station lost CPMs to drops {lost}:\n{_table(rows)}"
    assert keys.cpm(scen, 1) not in health.dropped_senders, health.dropped_senders
    if kind == "big":  # 10 MiB payloads are dropped before they are copied: memory stays flat
        assert health.dropped == {"too_large": sent}, health.dropped
        assert _peak_rss_mb(fusion.pid) < 400, _peak_rss_mb(fusion.pid)
    assert not health.errors, health.errors
    if rate:  # at a rate this machine's router keeps up with, the honest station is fused throughout
        with_honest = [1 in g.header.agents for _, g in during]
        assert sum(with_honest) >= 0.9 * len(during), f"station 1 in {sum(with_honest)}/{len(during)} grids"
