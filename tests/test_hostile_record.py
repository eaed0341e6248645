"""The recorder under a flood (Why 3: it lost 15 % of messages while logging "0 dropped: queue
full"): every message is either written or counted as dropped, by cause, in the summary line
and the log's end metadata."""

from __future__ import annotations

import os
import re
import sys
import time

from conftest import ROOT, console

from sim_bridge.mcap_io import reader

HERE = os.path.dirname(__file__)


def test_every_flooded_message_is_recorded_or_counted_dropped(router, procs, tmp_path):
    out = tmp_path / "flood.mcap"
    rec = procs.start(
        console("cp-record"),
        "--out",
        str(out),
        "--keys",
        "cp/recflood/**",
        "--connect",
        router,
        "--mode",
        "client",
        "--queue-mb",
        "4",
        "--no-visuals",
        "--status-every",
        "0",
        name="record",
    )
    deadline = time.monotonic() + 20
    while "recording" not in procs.output(rec):
        assert rec.poll() is None and time.monotonic() < deadline, procs.output(rec)
        time.sleep(0.1)
    env = {"PYTHONPATH": f"{HERE}{os.pathsep}{ROOT}"}
    # 10 MiB payloads, over the recorder's 4 MB queue: each one is dropped uncopied (too_large),
    # and a stream of small ones beside them is recorded
    big = procs.start(
        sys.executable,
        "-m",
        "helpers.flood",
        router,
        "cp/recflood/cpm/9000",
        "big",
        "2",
        "--rate",
        "20",
        name="big",
        env=env,
    )
    small = procs.start(
        sys.executable,
        "-m",
        "helpers.flood",
        router,
        "cp/recflood/cpm/",
        "invalid",
        "2",
        "--keys",
        "10",
        "--rate",
        "2000",
        name="small",
        env=env,
    )
    sent = {}
    for name, p in (("big", big), ("small", small)):
        deadline = time.monotonic() + 60
        while (m := re.search(r"sent (\d+)", procs.output(p))) is None:
            assert p.poll() is None and time.monotonic() < deadline, procs.output(p)
            time.sleep(0.05)
        sent[name] = int(m.group(1))
    time.sleep(2.0)
    rec.terminate()
    assert rec.wait(timeout=30) == 0, procs.output(rec)
    big.terminate()
    small.terminate()
    li = reader.info(out)
    end = li.metadata["cp_hybrid.recording.end"]
    recorded = sum(c.count for c in li.channels.values())
    assert int(end.get("dropped_too_large", 0)) == sent["big"], (end, sent)
    assert recorded + int(end["dropped_queue_full"]) == sent["big"] + sent["small"], (recorded, end, sent)
    assert f"dropped before writing: too_large {sent['big']}" in procs.output(rec), procs.output(rec)[-500:]
