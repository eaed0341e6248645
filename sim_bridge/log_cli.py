"""cp-log: inspect MCAP logs.

    cp-log info run.mcap [--json]
"""

from __future__ import annotations

import argparse
import json
import sys

from sim_bridge.mcap_io import reader


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="cp-log", description="Inspect cp-hybrid MCAP logs.")
    sub = p.add_subparsers(dest="cmd", required=True)
    pi = sub.add_parser("info", help="channels, counts, rates, time span, rejected messages")
    pi.add_argument("logs", nargs="+", help="MCAP file(s)")
    pi.add_argument("--json", action="store_true", help="machine-readable output")
    args = p.parse_args(argv)
    code = 0
    for path in args.logs:
        try:
            li = reader.info(path)
        except OSError as err:
            print(f"cp-log: cannot read {path}: {err.strerror or err}", file=sys.stderr)
            code = 3
            continue
        if args.json:
            print(json.dumps(li.to_dict(), indent=2))
        else:
            print(reader.format_info(li))
        if not li.stream.complete:
            code = max(code, 1)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
