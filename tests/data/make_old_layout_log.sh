#!/usr/bin/env bash
# Writes tests/data/old_layout_run.mcap: a short live run recorded by cp-fusion as it was at
# commit ce8d42b, before the configuration tree (its reliability reports hold the flat settings).
# The old sources run from a detached worktree with this checkout's virtualenv (same
# dependencies then, but cryptography); the processes talk over a cp-router on loopback.
#   tests/data/make_old_layout_log.sh [OLD_WORKTREE]   (default /tmp/cp-old-ce8d42b)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
old="${1:-/tmp/cp-old-ce8d42b}"
bin="$here/.venv/bin"
out="$here/tests/data/old_layout_run.mcap"
[[ -d "$old" ]] || git -C "$here" worktree add --detach "$old" ce8d42b
export PYTHONPATH="$old" PYTHONUNBUFFERED=1
cd "$old"
port="$("$bin/python" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
router="tcp/127.0.0.1:$port"
common=(--scenario oldlayout --connect "$router" --mode client)
logs="$(mktemp -d)"
pids=()
stop() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait || true; }
trap stop EXIT
"$bin/cp-router" --listen "$router" >"$logs/router.log" 2>&1 & pids+=($!)
sleep 2
rm -f "$out"
"$bin/cp-record" "${common[@]}" --out "$out" --no-visuals >"$logs/record.log" 2>&1 & rec=$!; pids+=($rec)
# settings away from the defaults where a translation could go wrong: renamed fields, stages
# switched on, an enum that becomes a section, the particle filter's fields, the tracker
"$bin/cp-fusion" "${common[@]}" --center=-80,0 --grid-size 180 --seed 3 --static-map truth --tracking predict \
    --screening --object-consensus boxes --particles 256 --pf-process-std 0.2 --pf-yaw-proposal prior \
    --motion-model paper --evidence binary --p-hit 0.9 --dilation-m 0.2 --cov-threshold-m 0.6 \
    --uncertainty-band 0.15 --fusion-stamp now --max-age-ms 600 >"$logs/fusion.log" 2>&1 & fus=$!; pids+=($fus)
for sid in 1 2; do
    "$bin/cp-agent" "${common[@]}" --station-id "$sid" --source sim --delay-ms 40 --jitter-ms 20 \
        >"$logs/agent$sid.log" 2>&1 & pids+=($!)
done
"$bin/cp-sim" "${common[@]}" --sumocfg "$here/scenarios/roundabout/roundabout.sumocfg" --pace realtime \
    --duration 5 --connected ids:cv1,cv2 --wait-agents 2 --loc-noise 1.0 >"$logs/sim.log" 2>&1
sleep 1
kill -TERM "$fus" "$rec"
wait "$fus" "$rec" || true
ls -l "$out"
echo "process logs: $logs"
