"""Writes tests/data/old_layout_configs.json with cp-fusion as it was at commit ce8d42b (before the
configuration tree): for each case, the settings an old reliability report recorded and what the
old core ran with (its FusionConfig, the PFParams its particle filters got, the grid).

Run with the old sources first on the path, from the old worktree (tests/data/make_old_layout_log.sh
makes one):  cd OLD && PYTHONPATH=OLD NEW/.venv/bin/python NEW/tests/data/make_old_layout_configs.py
"""

from __future__ import annotations

import dataclasses
import json
import shlex
import sys
from pathlib import Path

from cp_fusion_server.config import ServerConfig
from cp_fusion_server.core.pipeline import FusionCore
from cp_fusion_server.server_args import build_parser, config_from_args

if "grid_size" not in ServerConfig.model_fields:
    raise SystemExit("run with the old sources (commit ce8d42b) first on PYTHONPATH: see the docstring")

OUT = Path(__file__).resolve().parent / "old_layout_configs.json"
CASES: dict[str, list[str]] = {
    "bare": [],
    # the flags of tests/data/old_layout_run.mcap (make_old_layout_log.sh)
    "recorded_run": shlex.split(
        "--scenario oldlayout --center=-80,0 --grid-size 180 --seed 3 --static-map truth --tracking predict "
        "--screening --object-consensus boxes --particles 256 --pf-process-std 0.2 --pf-yaw-proposal prior "
        "--motion-model paper --evidence binary --p-hit 0.9 --dilation-m 0.2 --cov-threshold-m 0.6 "
        "--uncertainty-band 0.15 --fusion-stamp now --max-age-ms 600"
    ),
    "stages_and_tile": shlex.split(
        "--scenario s3 --region east --tile 0,0,60,40 --overlap-m 10 --zone-m 30 --resolution 0.25 "
        "--registration --cooperative-localization --trust-weighting --no-latency-compensation --object-consensus off "
        "--evidence soft --soft-sigma-scale 1.0 --grid-encoding float32 --clock wall --admit any --max-stations 10 "
        "--evict-after-s 3 --max-future-ms 100 --period-ms 50 --workers 2 --follow main --duration 7 "
        "--p-false-alarm 0.01 --static-map scenarios/roundabout/roundabout.poly.xml"
    ),
    "screening_hold": shlex.split(
        "--center 12.5,-3 --grid-size 64 --screening --screening-hold-max-s 2.5 --object-consensus agents "
        "--motion-model centre --seed 9 --fusion-stamp sim-step"
    ),
}
# a report that leaves fields out (as those of releases before a field existed): the old server
# read it with its own defaults
OMITTED = ("particles", "pf_process_std", "pf_yaw_proposal", "fusion_stamp", "object_consensus", "workers")


def _case(cfg: ServerConfig) -> dict:
    fc = cfg.fusion_config()
    core = FusionCore(fc)
    return {
        "recorded": cfg.model_dump_json(),
        "fusion_config": json.loads(fc.model_dump_json()),
        "pf_params": dataclasses.asdict(core.bank.params),
    }


def main() -> None:
    out = {}
    for name, argv in CASES.items():
        args = build_parser().parse_args(argv)
        out[name] = {"argv": argv, **_case(config_from_args(args, argv))}
    partial = {k: v for k, v in json.loads(out["recorded_run"]["recorded"]).items() if k not in OMITTED}
    out["omitted_fields"] = {"omitted": list(OMITTED), **_case(ServerConfig.model_validate(partial))}
    out["omitted_fields"]["recorded"] = json.dumps(partial)
    OUT.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    print(f"{OUT}: {len(out)} cases", file=sys.stderr)


if __name__ == "__main__":
    main()
