"""Process-level fuzzing: 12,000 seeded hostile CPM payloads against a live cp-fusion on a real
router, while an honest station publishes: no crash, no step error, every hostile message
counted as rejected (or dropped, by cause), not one honest CPM lost, grids on time. An honest CPM
counts as not lost when it was accepted, or superseded: it waited beside a newer CPM of its
station that the server took instead (a step fuses only each station's newest)."""

from __future__ import annotations

import os
import re
import sys
import time

from conftest import ROOT, console
from helpers.hostile import HonestAgent, Outputs, assert_grids_flow, start_fusion

HERE = os.path.dirname(__file__)
N_HOSTILE = 12_000
SEED = int(os.environ.get("CP_FUZZ_SEED", "13"))


def test_twelve_thousand_hostile_messages_against_a_live_fusion_server(router, bus, procs):
    scen = "fuzz"
    # The flood shares one router link and two cores with the honest station: on a loaded
    # machine an honest CPM can reach the intake over 500 ms late and be rejected, rightly, as
    # too_old (stale data; test_intake tests the stamp window, as test_hostile_flood notes).
    # Here every honest CPM must survive the hostile ones, so the age window is wide.
    fusion = start_fusion(procs, console, router, scen, "--max-age-ms", "5000")
    out = Outputs(bus, scen)
    agent = HonestAgent(bus, scen, 1, period_s=0.05)  # its token now, its CPMs once fusion runs
    out.wait_grids(5)
    out.wait_alive(1)  # and once fusion holds its token: a CPM before it would be refused, rightly
    agent.start()
    env = {"PYTHONPATH": f"{HERE}{os.pathsep}{ROOT}"}
    fuzz = procs.start(
        sys.executable, "-m", "helpers.fuzz", router, scen, str(N_HOSTILE), str(SEED), name="fuzz", env=env
    )
    t0 = time.monotonic()
    deadline = t0 + 60
    while (m := re.search(r"sent (\d+)", procs.output(fuzz))) is None:
        assert fuzz.poll() is None and time.monotonic() < deadline, procs.output(fuzz)
        out.poll()
        time.sleep(0.05)
    sent = int(m.group(1))
    assert sent == N_HOSTILE

    def hostile(h) -> int:
        return sum(h.rejected.values()) + sum(h.dropped.values())

    out.settled_health(hostile)
    agent.stop()
    t1 = time.monotonic()
    time.sleep(0.3)
    final = out.settled_health()
    fuzz.terminate()
    assert fusion.poll() is None, procs.output(fusion)
    assert not final.errors, final.errors
    assert hostile(final) == sent, f"{hostile(final)} of {sent}: rejected {final.rejected}, dropped {final.dropped}"
    # not one honest CPM lost: each was accepted or superseded, none duplicated or reordered;
    # only the honest station is ever accepted, so every superseded CPM is one of its own, and
    # superseded is not lost only if the fused state used a newer CPM of that station: the last
    # one sent (newer than every other) is named as fused by a grid
    assert final.accepted + final.superseded == len(agent.sent), (final.accepted, len(agent.sent), final)
    assert final.duplicates == 0 and final.out_of_order == 0
    fused = {i.seq for _, g in out.grid_msgs for i in g.header.inputs if i.station_id == 1}
    assert agent.sent[-1] in fused, (agent.sent[-1], max(fused, default=None))
    during = [(t, g) for t, g in out.grid_msgs if t0 <= t <= t1]
    stamps = [t for t, _ in during]
    assert len(stamps) >= 0.5 * (t1 - t0) / 0.1, len(stamps)
    assert_grids_flow(during)
    assert len(final.rejected) >= 10, final.rejected  # the fuzzer reached many different checks
