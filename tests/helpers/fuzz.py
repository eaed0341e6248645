"""Seeded hostile payloads for CPM keys, and a process that publishes them.

    python -m helpers.fuzz ENDPOINT SCENARIO N SEED

Every payload is built from a valid CPM by one mutation (random bytes, flipped bytes, a cut,
a field replaced by a hostile JSON value, deep nesting, a huge list, a duplicated key,
coerced types) and sent on a key of a station without a liveliness token (or a malformed
station key), so a correct receiver rejects every one. Prints ``sent N`` and stays connected
until killed (nothing still queued is lost).
"""

from __future__ import annotations

import json
import random
import sys
import time

from cp_schemas import keys
from helpers import samples

HOSTILE_VALUES = [
    None,
    True,
    False,
    "",
    "x" * 5000,
    "NaN",
    1e309,
    -1e309,
    2**64,
    -(2**63) - 1,
    1e6 + 1,
    -0.0,
    [],
    {},
    [[[[[]]]]],
    {"a": {"b": {"c": {}}}},
    "1",
    "\u0000",
    0.1,
    7,
    -7,
]


def paths(doc, prefix=(), per_list: int | None = None):
    """Every path to a value in a JSON document (the first ``per_list`` items of each list)."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield prefix + (k,)
            yield from paths(v, prefix + (k,), per_list)
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:per_list]):
            yield prefix + (i,)
            yield from paths(v, prefix + (i,), per_list)


def _set(doc, path, value):
    for p in path[:-1]:
        doc = doc[p]
    doc[path[-1]] = value


def mutate(rng: random.Random, base: bytes) -> bytes:
    """One hostile variant of the valid JSON payload ``base``."""
    kind = rng.randrange(9)
    if kind == 0:
        return bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 300)))
    if kind == 1:
        b = bytearray(base)
        for _ in range(rng.randrange(1, 8)):
            b[rng.randrange(len(b))] = rng.getrandbits(8)
        return bytes(b)
    if kind == 2:
        return base[: rng.randrange(len(base))]
    if kind == 3:
        depth = rng.choice([100, 1000, 20000])
        return b'{"header":' + b"[" * depth + b"]" * depth + b"}"
    if kind == 4:
        return base[:-1] + b',"objects":[' + b",".join([b'{"object_id":1,"x":0,"y":0}'] * 300) + b"]}"
    doc = json.loads(base)
    if kind == 5:  # a duplicated key: valid JSON, two meanings
        return base.replace(b'"seq":', b'"seq":1,"seq":', 1)
    if kind == 6:  # an unknown field somewhere
        path = rng.choice(list(paths(doc)))
        target = doc
        for p in path[:-1]:
            target = target[p]
        if isinstance(target, dict):
            target["evil"] = 1
        return json.dumps(doc).encode()
    path = rng.choice([p for p in paths(doc) if p[-1] != "seq"])
    _set(doc, path, rng.choice(HOSTILE_VALUES))
    raw = json.dumps(doc, allow_nan=True).encode()
    if kind == 8:
        raw = raw.replace(b'"station_id": ', b'"station_id": "', 1)
    return raw


def hostile_key(rng: random.Random, scenario: str) -> str:
    sid = rng.choice(["9001", "9002", "abc", "-1", "99999999999", "1.5", "0x10"])
    return f"{keys.ROOT}/{scenario}/cpm/{sid}"


def main() -> int:
    from cp_schemas.bus import Bus, BusConfig

    endpoint, scenario, n, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    rng = random.Random(seed)
    base = samples.cpm(station_id=9001, n_objects=5, t_ns=time.time_ns()).model_dump_json().encode()
    payloads = [(hostile_key(rng, scenario), mutate(rng, base)) for _ in range(n)]
    with Bus(BusConfig(mode="client", connect=[endpoint])) as bus:
        time.sleep(0.5)
        for key, payload in payloads:
            bus.publish(key, payload, large=False)
        print(f"sent {len(payloads)}", flush=True)
        time.sleep(60)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
