"""Flood keys with plain Zenoh puts from its own process, as fast as it can, then print how many
messages were put. Usage:

    python -m helpers.flood ENDPOINT KEY_PREFIX KIND SECONDS [--keys N] [--rate HZ] [--drop]

KIND: invalid (garbage), valid (CPMs of invented stations), big (10 MiB payloads). With
``--keys N`` the puts rotate over KEY_PREFIX/0 .. KEY_PREFIX/N-1. Congestion control is
Block (every put reaches the router, so receivers can account for each one) unless ``--drop``.
Prints ``sent N`` when done, then stays connected (the caller ends it) so nothing queued is lost.
"""

from __future__ import annotations

import sys
import time

import zenoh

from cp_schemas import models
from helpers import samples

FIRST = 9000
SENTINEL = 1_111_111_111_111_111_111


def payloads(kind: str, n_keys: int) -> list[bytes]:
    ids = range(FIRST, FIRST + n_keys)
    if kind == "invalid":
        v = str(models.PROTOCOL_VERSION).encode()  # the right version: the next field is what is wrong
        return [
            b'{"header":{"protocol_version":' + v + b',"station_id":' + str(i).encode() + b',"seq":"x"}}' for i in ids
        ]
    if kind == "valid":  # stamped SENTINEL: replaced by the time of sending (19 digits both)
        return [samples.cpm(station_id=i, n_objects=3, t_ns=SENTINEL).model_dump_json().encode() for i in ids]
    if kind == "big":
        return [b"{" + b" " * (10 * 2**20) + b"}"]
    raise SystemExit(f"unknown kind {kind}")


def main() -> int:
    endpoint, prefix, kind, seconds = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
    n_keys = int(sys.argv[sys.argv.index("--keys") + 1]) if "--keys" in sys.argv else 1
    rate = float(sys.argv[sys.argv.index("--rate") + 1]) if "--rate" in sys.argv else 0.0
    cc = zenoh.CongestionControl.DROP if "--drop" in sys.argv else zenoh.CongestionControl.BLOCK
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    body = payloads(kind, n_keys)
    with zenoh.open(conf) as session:
        pubs = [
            session.declare_publisher(f"{prefix}{FIRST + i}" if "--keys" in sys.argv else prefix, congestion_control=cc)
            for i in range(n_keys)
        ]
        time.sleep(0.5)
        sent = 0
        t_start = time.monotonic()
        t_end = t_start + seconds
        while (now := time.monotonic()) < t_end:
            if rate and sent > (now - t_start) * rate:
                time.sleep(0.001)
                continue
            stamp = str(time.time_ns()).encode()
            batch = [b.replace(str(SENTINEL).encode(), stamp) for b in body] if kind == "valid" else body
            n = 100 if not rate or rate >= 1000 else 1
            for i in range(n):
                j = (sent + i) % n_keys
                pubs[j].put(batch[j % len(batch)])
            sent += n
        print(f"sent {sent}", flush=True)
        time.sleep(30.0)  # stay connected: what is still queued here must reach the router
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
