# A real vehicle joins the run (hybrid / vehicle-in-the-loop), beside the six virtual agents:
#   VEHICLE7_ORIGIN=48.1351,11.5820 CP_SIM_ARGS=--hybrid \
#     docker compose -f compose.yaml -f compose.vehicle.yaml up
# The vehicle's own stack sends its ego state + perceived objects as NDJSON records (the format
# in docs/real-vehicle.md) by UDP to this host's port ${VEHICLE7_UDP_PORT:-5005}; cp-agent turns
# them into CPMs with the same rate/delay/jitter/loss options and liveliness as a virtual agent.
# With --hybrid, cp-sim mirrors the vehicle into SUMO so the virtual agents see (and are
# occluded by) it. For a vehicle that speaks Zenoh itself, use `--input zenoh` and no ports.
services:
  vehicle7:
    image: ${CP_IMAGE:-cp-hybrid:latest}
    init: true
    stop_signal: SIGINT
    labels:
      cp-hybrid.harness: "1"
    command: >-
      cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 7 --source real
      --input udp:5005 --bind 0.0.0.0 --origin ${VEHICLE7_ORIGIN:-0,0}
      --mode client --connect tcp/router:7447
      --rate-hz ${VEHICLE7_RATE_HZ:-10} --delay-ms ${VEHICLE7_DELAY_MS:-0}
      --jitter-ms ${VEHICLE7_JITTER_MS:-0} --loss ${VEHICLE7_LOSS:-0}
    ports:
      - "${VEHICLE7_UDP_PORT:-5005}:5005/udp"
    networks: [edge]
    depends_on: [router]
