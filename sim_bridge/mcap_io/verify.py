"""cp-log verify: check the signature of every recorded fusion output (or of any key).

Each raw message of the selected keys is paired with its ``cp/_attribution`` record
(``attribution``) and its signature checked against the trusted keys, whatever the recorder
concluded live. One line per message that is not ``verified`` (``--each``: every message), then
per key the counts by status and the sessions it came from. Exit 1 when any selected message is
``unsigned`` or ``bad_signature``, or none was found; 3 on a damaged file.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter, defaultdict

from cp_schemas import signing

from . import reader
from .attribution import attributed

OUTPUT_KEYS = ["cp/*/grid/*", "cp/*/uncertainty/*", "cp/*/reliability/*"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    pv = sub.add_parser(
        "verify",
        help="check each recorded grid, uncertainty map and report against trusted signing keys; "
        "exit 1 on any unsigned or bad_signature message",
    )
    pv.add_argument("logs", nargs="+", help="MCAP file(s) written by cp-record")
    signing.add_trust_key_argument(
        pv,
        "Ed25519 public key (or folder of them) of a signer to trust, e.g. certs/fusion-main/signing-pub.pem",
        required=True,
    )
    pv.add_argument(
        "--keys",
        action="append",
        default=None,
        metavar="KEYEXPR",
        help=f"key expression to check (repeatable; default the fusion outputs {' '.join(OUTPUT_KEYS)})",
    )
    pv.add_argument("--each", action="store_true", help="print every message, verified ones too")


def run(args: argparse.Namespace) -> int:
    import zenoh

    verifier = signing.Verifier.from_files(args.trust_key)
    patterns = [zenoh.KeyExpr(k) for k in (args.keys or OUTPUT_KEYS)]
    code = 0
    for path in args.logs:
        counts: dict[str, Counter[str]] = defaultdict(Counter)
        sources: dict[str, set[str]] = defaultdict(set)
        hit: dict[str, bool] = {}
        result = reader.StreamResult()
        stream = (
            (lm.kind, lm.topic, lm.message.log_time, lm.message.data) for lm in reader.iter_messages(path, result)
        )
        try:
            for m in attributed(stream):
                if hit.setdefault(m.key, any(p.intersects(zenoh.KeyExpr(m.key)) for p in patterns)) is False:
                    continue
                v = verifier.check(m.key, m.payload, m.attachment)
                counts[m.key][v.label] += 1
                sources[m.key].add(m.source[:8] or "-")
                if args.each or v.status != signing.Status.VERIFIED:
                    print(
                        f"{v.label:<26} {m.key} log_time={m.log_time_ns} source={m.source[:8] or '-'} "
                        f"signer={v.key_id or '-'}"
                    )
        except OSError as err:
            print(f"cp-log: cannot read {path}: {err.strerror or err}", file=sys.stderr)
            code = 3
            continue
        print(f"{path}:")
        for key in sorted(counts):
            by = ", ".join(f"{n} {label}" for label, n in sorted(counts[key].items()))
            print(f"  {key}: {by}; sources {len(sources[key])} ({', '.join(sorted(sources[key]))})")
        bad = sum(n for c in counts.values() for label, n in c.items() if label != signing.Status.VERIFIED)
        if not counts:
            print("  no message of the selected keys")
        if result.error:
            print(f"  damaged: {result.error}", file=sys.stderr)
            code = 3
        elif bad or not counts:
            code = max(code, 1)
    return code
