"""deploy/harness: the dockerised multi-host test harness (run it as `deploy/harness`).

One command: builds the base image, wheelhouse and cp-hybrid image (each cached), then runs
each scenario on its own compose project (unique name, private internal networks), checks from
outside the containers (the bus, from this host, and the recorder's MCAP file, copied out),
tears every container, network and volume it made down again, even on failure or Ctrl-C, and
prints each scenario's result and timing. Exit status: 0 all passed (pending ones allowed
unless --strict), 1 a scenario failed, 2 the build failed.

    deploy/harness                       # build + every scenario
    deploy/harness --list                # scenario names and what each needs
    deploy/harness -s image-smoke        # some scenarios only (comma-separated or repeated)
    deploy/harness --build-only          # just the (cached) build, with timings
    deploy/harness --keep                # leave the stacks up for inspection (cleanup: --cleanup)

Scenarios are data: the list SCENARIOS in harnesslib/scenarios.py; add one by writing a function
`def scn_name(h: Harness) -> str` (return a one-line detail, raise Fail/Pending) and a
Scenario(...) entry naming the console scripts it needs. A scenario whose entry points are not
importable in the image yet is reported PENDING, not run.
"""

from __future__ import annotations

import argparse
import atexit
import json
import shutil
import signal
import sys
import time
from pathlib import Path

from harnesslib.base import CACHE, CLEANUP, LABEL, T0, Fail, Result, run
from harnesslib.build import Harness
from harnesslib.scenarios import SCENARIOS


def report(h: Harness, results: list[Result]) -> None:
    print("\n== cp-hybrid harness ==")
    for step, sec, how in h.build_times:
        print(f"  build  {step:<16} {sec:7.1f} s  ({how})")
    if h.image:
        print(f"  image  {h.image}")
    for r in results:
        first, *rest = (r.detail or "").splitlines() or [""]
        print(f"  {r.status:<7} {r.name:<16} {r.seconds:7.1f} s  {first}")
        if r.status == "FAIL" and rest:
            print("\n".join("            " + x for x in rest[-25:]))
    print(f"  total {time.monotonic() - T0:.1f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="deploy/harness", description=__doc__.split("\n\n")[0])
    ap.add_argument("-s", "--scenario", action="append", default=[], help="scenario name(s); default: all")
    ap.add_argument("--list", action="store_true", help="list the scenarios and exit")
    ap.add_argument("--build-only", action="store_true")
    ap.add_argument("--rebuild", action="store_true", help="ignore every cache")
    ap.add_argument("--keep", action="store_true", help="do not tear the stacks down (debugging)")
    ap.add_argument("--strict", action="store_true", help="PENDING scenarios count as failures")
    ap.add_argument("--cleanup", action="store_true", help="remove everything labelled cp-hybrid.harness and exit")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args(argv)

    if args.list:
        for sc in SCENARIOS:
            print(f"{sc.name:<16} {sc.about}  [needs: {', '.join(sc.needs) or '-'}]")
        return 0
    if args.cleanup:
        for kind, rm in (
            (["ps", "-aq"], ["rm", "-f", "-v"]),
            (["network", "ls", "-q"], ["network", "rm"]),
            (["volume", "ls", "-q"], ["volume", "rm", "-f"]),
        ):
            ids = run(["docker", *kind, "--filter", f"label={LABEL}"], check=False, quiet=True).stdout.split()
            ids += run(["docker", *kind, "--filter", f"label={LABEL}.run"], check=False, quiet=True).stdout.split()
            if ids:
                run(["docker", *rm, *sorted(set(ids))], check=False)
        return 0

    names = [n for arg in args.scenario for n in arg.split(",") if n]
    unknown = [n for n in names if n not in {s.name for s in SCENARIOS}]
    if unknown:
        ap.error(f"unknown scenario(s) {unknown}; try --list")
    selected = [s for s in SCENARIOS if not names or s.name in names]

    CACHE.mkdir(parents=True, exist_ok=True)
    h = Harness(args)

    def on_signal(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, on_signal)

    def final_cleanup() -> None:
        if not CLEANUP.done:
            CLEANUP.done = True
            if not args.keep:
                CLEANUP.sweep()
            shutil.rmtree(h.work, ignore_errors=True)

    atexit.register(final_cleanup)

    results: list[Result] = []
    code = 0
    try:
        try:
            h.build()
        except Fail as e:
            results.append(Result("build", "FAIL", time.monotonic() - T0, str(e)))
            code = 2
        if code == 0 and not args.build_only:
            results += h.run_scenarios(selected)
    except KeyboardInterrupt as e:
        results.append(Result("interrupted", "FAIL", 0.0, str(e) or "Ctrl-C"))
        code = 130
    finally:
        final_cleanup()
    report(h, results)
    if args.json:
        args.json.write_text(
            json.dumps({"image": h.image, "build": h.build_times, "results": [r.__dict__ for r in results]}, indent=2)
        )
    if code:
        return code
    bad = [r for r in results if r.status == "FAIL" or (args.strict and r.status == "PENDING")]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
