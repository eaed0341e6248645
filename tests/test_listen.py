"""cp-listen as a user runs it: a real router, a real cp-listen process, every kind of sample
that can appear on the bus (every model of ours, the retained map frame, keys without a model,
invalid payloads), in line mode and in table mode."""

from __future__ import annotations

import re
import time

from conftest import console
from helpers import samples
from helpers.publish_samples import key_for

from cp_schemas import keys, mapframe
from cp_schemas.listen_cli import build_parser, keyexpr_of

SCEN = "lsn"
FRAME = mapframe.MapFrame(scenario=SCEN, origin=mapframe.GeoPoint(lat=48.1, lon=11.5), origin_source="cli")
BAD_MAP = FRAME.model_dump_json().replace('"lat":48.1', '"lat":500.0').encode()  # valid but for one field
NO_MODEL_KEY = f"cp/{SCEN}/foo/bar"


def _until_heard(bus, procs, listener, want: str) -> None:
    """Publish a sample on a key without a model until the listener shows it: its subscription
    has then reached the router, and every later sample reaches it too."""
    deadline = time.monotonic() + 30
    while want not in procs.output(listener):
        assert listener.poll() is None, procs.output(listener)
        assert time.monotonic() < deadline, procs.output(listener)[-3000:]
        bus.publish(f"cp/{SCEN}/ping", b"ping")
        time.sleep(0.2)


def _publish_everything(bus) -> None:
    for kind, make in samples.ALL.items():
        bus.publish(key_for(kind, SCEN), make())
    bus.publish(keys.map_frame(SCEN), FRAME)
    bus.publish(keys.map_frame(SCEN), BAD_MAP)
    bus.publish(NO_MODEL_KEY, b"\x00\x01\x02")


def test_line_mode_shows_every_sample_and_survives_all_of_them(bus, router, procs):
    # an explicit pattern wins over --scenario
    listener = procs.start(
        console("cp-listen"), f"cp/{SCEN}/**", "--scenario", "elsewhere", "--connect", router, name="listen"
    )
    _until_heard(bus, procs, listener, f"cp/{SCEN}/ping")
    _publish_everything(bus)
    out = procs.wait_output(listener, lambda o: NO_MODEL_KEY in o and o.count(f"cp/{SCEN}/map ") == 2)
    lines = out.splitlines()
    for kind in samples.ALL:
        assert sum(line.startswith(key_for(kind, SCEN) + " ") for line in lines) == 1, kind
    cpm = next(line for line in lines if line.startswith(keys.cpm(SCEN, 7) + " "))
    assert cpm.split()[1:3] == ["7", "1"]  # sender (station), seq
    frame = [line for line in lines if line.startswith(f"cp/{SCEN}/map ") and "REJECTED" not in line]
    assert len(frame) == 1 and frame[0].split()[1:4] == ["map:cli", "-", "-"]  # no seq, no stamp
    bad = [line for line in lines if line.startswith(f"cp/{SCEN}/map ") and "REJECTED" in line]
    assert len(bad) == 1 and "out_of_range:origin.lat" in bad[0]
    other = [line for line in lines if line.startswith(NO_MODEL_KEY + " ")]
    assert len(other) == 1 and "(no model)" in other[0] and " 3 " in other[0]  # by key and size
    assert listener.poll() is None and "Traceback" not in out


def test_table_mode_with_scenario_lists_every_key_and_keeps_running(bus, router, procs):
    listener = procs.start(
        console("cp-listen"), "--scenario", SCEN, "--table", "0.5", "--connect", router, name="listen"
    )
    procs.wait_output(listener, f"listening on cp/{SCEN}/**")
    _until_heard(bus, procs, listener, f"cp/{SCEN}/ping")
    _publish_everything(bus)

    def table_done(out: str) -> bool:
        last = out.rsplit("\nkey ", 1)[-1]
        return re.search(rf"^{NO_MODEL_KEY} .* 1 +0 ", last, re.M) is not None and f"cp/{SCEN}/map " in last

    out = procs.wait_output(listener, table_done)
    table = out.rsplit("\nkey ", 1)[-1].splitlines()
    rows = {line.split()[0]: line.split() for line in table[1:] if line.startswith("cp/")}
    for kind in samples.ALL:
        assert rows[key_for(kind, SCEN)][2:4] == ["1", "0"], kind  # count, rejected
    assert rows[f"cp/{SCEN}/map"][1:4] == ["map:cli", "2", "1"]  # one frame, one invalid payload
    assert listener.poll() is None and "Traceback" not in out


def test_the_key_expression_default_and_precedence():
    p = build_parser()
    assert keyexpr_of(p.parse_args([])) == "cp/**"
    assert keyexpr_of(p.parse_args(["--scenario", "eco01"])) == "cp/eco01/**"
    assert keyexpr_of(p.parse_args(["cp/x/cpm/*", "--scenario", "eco01"])) == "cp/x/cpm/*"
    assert "wins over --scenario" in p.format_help()
