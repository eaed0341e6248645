"""Publish one sample of every wire model (and optionally bad payloads) from its own process.

Usage: python -m helpers.publish_samples ENDPOINT SCENARIO [--bad | --only-bad] [--repeat N]
"""

from __future__ import annotations

import sys
import time

from cp_schemas import keys, models
from cp_schemas.bus import Bus, BusConfig
from helpers import samples

_V = b'"protocol_version":%d' % models.PROTOCOL_VERSION  # bad for another reason than the version
BAD = [
    b"\x00\xffgarbage\x10",
    b'{"header": {' + _V + b', "station_id": 7',
    b'{"header":{' + _V + b',"station_id":7,"generation_time_ns":1,"seq":1},"originating_vehicle":{"x":NaN,"y":0}}',
    None,  # huge list, built below
    b'{"header":{"protocol_version":99,"station_id":7,"generation_time_ns":1,"seq":1},'
    b'"originating_vehicle":{"x":0,"y":0}}',
    b'{"header":{' + _V + b',"station_id":7,"generation_time_ns":1,"seq":1},'
    b'"originating_vehicle":{"x":0,"y":0},"evil":1}',
    b'{"header":{' + _V + b',"station_id":7,"generation_time_ns":1,"seq":1},'
    b'"originating_vehicle":{"x":0,"y":0,"vx":5000}}',
]


def huge_list() -> bytes:
    obj = b'{"object_id":1,"x":0,"y":0}'
    return (
        b'{"header":{' + _V + b',"station_id":7,"generation_time_ns":1,"seq":1},'
        b'"originating_vehicle":{"x":0,"y":0},"objects":[' + b",".join([obj] * 1000) + b"]}"
    )


def key_for(kind: str, scenario: str) -> str:
    builder = keys.truth_grid if kind == "truthgrid" else getattr(keys, kind)
    if kind in ("cpm", "view"):
        return builder(scenario, 7)
    if kind in ("grid", "uncertainty", "reliability"):
        return builder(scenario, "main")
    return builder(scenario)


def main() -> int:
    endpoint, scenario = sys.argv[1], sys.argv[2]
    bad = "--bad" in sys.argv or "--only-bad" in sys.argv
    good = "--only-bad" not in sys.argv
    repeat = int(sys.argv[sys.argv.index("--repeat") + 1]) if "--repeat" in sys.argv else 1
    with Bus(BusConfig(mode="client", connect=[endpoint])) as bus:
        time.sleep(0.5)  # let the subscriber's interest reach us
        for _ in range(repeat):
            for kind, make in samples.ALL.items() if good else ():
                bus.publish(key_for(kind, scenario), make())
            if bad:
                for payload in BAD:
                    bus.publish(keys.cpm(scenario, 7), huge_list() if payload is None else payload)
            time.sleep(0.05)
        time.sleep(0.5)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
