"""cp-log: inspect MCAP logs.

cp-log info run.mcap [--json]
cp-log validate run.mcap      every message against the JSON Schema stored with it; exit 1 on
                              an invalid message, 3 on a damaged, truncated or non-MCAP file
cp-log reproduce run.mcap     recompute every recorded fused grid with a fresh fusion core
cp-log layout -o layout.json  a Foxglove layout (grid, uncertainty, vehicles, agents) for a scenario
cp-log verify run.mcap --trust-key PEM   the signature of every recorded grid, uncertainty map
                              and report: exit 1 on an unsigned or bad_signature one
cp-log stitch run.mcap -o stitched.mcap   the tiles of a sharded run as one grid per step (steps
                              missing a tile dropped, counted)
"""

from __future__ import annotations

import json
import sys

from cp_schemas.cli import ArgumentParser, entry_point
from sim_bridge.mcap_io import reader, verify


@entry_point("cp-log")
def main(argv: list[str] | None = None) -> int:
    p = ArgumentParser(prog="cp-log", description="Inspect cp-hybrid MCAP logs.")
    sub = p.add_subparsers(dest="cmd", required=True)
    pi = sub.add_parser("info", help="channels, counts, rates, time span, rejected messages")
    pi.add_argument("logs", nargs="+", help="MCAP file(s)")
    pi.add_argument("--json", action="store_true", help="machine-readable output")
    pv = sub.add_parser("validate", help="check every message against the JSON Schema stored in the log")
    pv.add_argument("logs", nargs="+", help="MCAP file(s)")
    pr = sub.add_parser(
        "reproduce",
        help="recompute every recorded fused grid from the log's CPMs with a "
        "fresh fusion core (same config and seed) and compare",
    )
    pr.add_argument("log", help="MCAP file")
    pr.add_argument("--region", default="main")
    pl = sub.add_parser(
        "layout", help="write a Foxglove layout for a scenario's logs (Foxglove: Layouts -> Import from file)"
    )
    pl.add_argument("--scenario", default="roundabout", help="the key space cp/<scenario>/... of the log")
    pl.add_argument("--region", default="main", help="fusion region whose grids to show")
    pl.add_argument(
        "--float32",
        action="store_true",
        help="the log's fused grid is float32 (cp-fusion --grid-encoding float32): colour 0..1 instead of 0..254",
    )
    pl.add_argument("-o", "--out", default="-", help="output file (default: stdout)")
    ps = sub.add_parser(
        "stitch",
        help="the tiles of a sharded run (cp-fusion --tile) as one grid per step, region 'stitched', in a new "
        "log: each step from the tiles stamped with that step only; a step missing a tile is dropped and counted",
    )
    ps.add_argument("log", help="MCAP file")
    ps.add_argument("-o", "--out", required=True, help="output MCAP file")
    verify.add_parser(sub)
    args = p.parse_args(argv)
    if args.cmd == "verify":
        return verify.run(args)
    if args.cmd == "stitch":
        from sim_bridge.mcap_io.stitch import stitch_log

        try:
            report = stitch_log(args.log, args.out)
        except (OSError, ValueError) as err:
            print(f"cp-log: cannot stitch {args.log}: {err}", file=sys.stderr)
            return 3
        print("\n".join([f"{args.out}: {report.lines()[0]}", *report.lines()[1:]]))
        return 0 if report.written else 1
    if args.cmd == "layout":
        from sim_bridge.mcap_io.layout import cp_layout

        text = cp_layout(args.scenario, args.region, args.float32).to_json()
        if args.out == "-":
            print(text)
        else:
            with open(args.out, "w") as f:
                f.write(text + "\n")
        return 0
    if args.cmd == "validate":
        return _validate(args.logs)
    if args.cmd == "reproduce":
        return _reproduce(args.log, args.region)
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


def _validate(paths: list[str]) -> int:
    code = 0
    for path in paths:
        try:
            checked, errors, res = reader.validate(path)
        except OSError as err:
            print(f"cp-log: cannot read {path}: {err.strerror or err}", file=sys.stderr)
            code = 3
            continue
        for line in errors:
            if line:
                print(f"  INVALID {line}")
        state = "" if res.complete else f" (file damaged or incomplete: {res.error or 'no footer'})"
        print(f"{path}: {checked} messages checked, {len(errors)} invalid{state}")
        if errors:
            code = max(code, 1)
        if not res.complete:  # damaged, truncated or not an MCAP file at all
            code = max(code, 3)
    return code


if __name__ == "__main__":
    raise SystemExit(main())


def _reproduce(path: str, region: str) -> int:
    from cp_fusion_server.reproduce import reproduce

    try:
        res = reproduce(((k, m) for k, m, _lt, _pt in reader.iter_models(path)), region=region)
    except (OSError, ValueError) as err:
        print(f"cp-log: cannot reproduce {path}: {err}", file=sys.stderr)
        return 3
    print(
        f"{path}: {res.grids} fused grids recomputed, {res.identical} identical, "
        f"max |dp| = {res.max_abs_diff:.3g}, {res.missing_inputs} inputs missing from the log"
    )
    return 0 if res.ok else 1
