# cp-hybrid as containers, one per process, each on its own network address.
#
#   cd deploy && docker compose up --build          # normal machine: builds deploy/Dockerfile from PyPI
#   CP_IMAGE=cp-hybrid:<tag> docker compose up      # an image built already (deploy/harness does this)
#
# Networks (private bridges, nothing published on the host; see compose.publish.yaml):
#   edge  router, sim, agent1..agent6        (the "vehicle side")
#   core  router, fusion, recorder           (the "server side")
# Per-agent network behaviour, all from the environment (or a .env file beside this one):
#   AGENTn_RATE_HZ (10)  AGENTn_DELAY_MS (0)  AGENTn_JITTER_MS (0)  AGENTn_LOSS (0, a fraction)
#   CP_AGENT_ARGS: more cp-agent flags for every agent (e.g. --zone-m 10, see compose.sharded.yaml)
# The recorder writes /data/run.mcap into the volume "recordings" (or CP_DATA=/host/dir).
# Works with Compose v2 (`docker compose`) and v1.29 (`docker-compose`).

x-cp: &cp
  image: ${CP_IMAGE:-cp-hybrid:latest}
  init: true                 # tini: signals reach the Python process, zombies are reaped
  stop_signal: SIGINT        # every cp-* tool shuts down cleanly on SIGINT (the recorder finishes its file)
  stop_grace_period: 10s
  labels:
    cp-hybrid.harness: "1"
  environment:
    CP_SCENARIO: ${CP_SCENARIO:-roundabout}
    PYTHONUNBUFFERED: "1"

x-agent: &agent
  <<: *cp
  cap_add: [NET_ADMIN]       # tc netem inside the agent's network namespace (delay, loss, cut-off)
  networks: [edge]
  depends_on: [router, sim]

services:
  router:
    <<: *cp
    build:
      context: ..
      dockerfile: deploy/Dockerfile
      args:
        BASE_IMAGE: ${CP_BASE_IMAGE:-python:3.11-slim}
    command: cp-router --listen tcp/0.0.0.0:7447 --bus.zenoh-config /etc/cp-hybrid/routers/single.json5 --scenario ${CP_SCENARIO:-roundabout}
    volumes:
      - ./routers:/etc/cp-hybrid/routers:ro
    networks:
      edge: { aliases: [router-a] }
      core: { aliases: [router-a] }

  sim:
    <<: *cp
    command: cp-sim --scenario ${CP_SCENARIO:-roundabout} --sumocfg /opt/cp-hybrid/scenarios/${CP_SCENARIO:-roundabout}/${CP_SCENARIO:-roundabout}.sumocfg --pace realtime --mode client --connect tcp/router:7447 ${CP_SIM_ARGS:-}
    networks: [edge]
    depends_on: [router]

  agent1:
    <<: *agent
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 1 --source sim --mode client --connect ${AGENT1_CONNECT:-tcp/router:7447} --rate-hz ${AGENT1_RATE_HZ:-10} --delay-ms ${AGENT1_DELAY_MS:-0} --jitter-ms ${AGENT1_JITTER_MS:-0} --loss ${AGENT1_LOSS:-0} ${CP_AGENT_ARGS:-}
  agent2:
    <<: *agent
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 2 --source sim --mode client --connect ${AGENT2_CONNECT:-tcp/router:7447} --rate-hz ${AGENT2_RATE_HZ:-10} --delay-ms ${AGENT2_DELAY_MS:-0} --jitter-ms ${AGENT2_JITTER_MS:-0} --loss ${AGENT2_LOSS:-0} ${CP_AGENT_ARGS:-}
  agent3:
    <<: *agent
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 3 --source sim --mode client --connect ${AGENT3_CONNECT:-tcp/router:7447} --rate-hz ${AGENT3_RATE_HZ:-10} --delay-ms ${AGENT3_DELAY_MS:-0} --jitter-ms ${AGENT3_JITTER_MS:-0} --loss ${AGENT3_LOSS:-0} ${CP_AGENT_ARGS:-}
  agent4:
    <<: *agent
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 4 --source sim --mode client --connect ${AGENT4_CONNECT:-tcp/router:7447} --rate-hz ${AGENT4_RATE_HZ:-10} --delay-ms ${AGENT4_DELAY_MS:-0} --jitter-ms ${AGENT4_JITTER_MS:-0} --loss ${AGENT4_LOSS:-0} ${CP_AGENT_ARGS:-}
  agent5:
    <<: *agent
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 5 --source sim --mode client --connect ${AGENT5_CONNECT:-tcp/router:7447} --rate-hz ${AGENT5_RATE_HZ:-10} --delay-ms ${AGENT5_DELAY_MS:-0} --jitter-ms ${AGENT5_JITTER_MS:-0} --loss ${AGENT5_LOSS:-0} ${CP_AGENT_ARGS:-}
  agent6:
    <<: *agent
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 6 --source sim --mode client --connect ${AGENT6_CONNECT:-tcp/router:7447} --rate-hz ${AGENT6_RATE_HZ:-10} --delay-ms ${AGENT6_DELAY_MS:-0} --jitter-ms ${AGENT6_JITTER_MS:-0} --loss ${AGENT6_LOSS:-0} ${CP_AGENT_ARGS:-}

  fusion:
    <<: *cp
    command: cp-fusion --scenario ${CP_SCENARIO:-roundabout} --mode client --connect tcp/router:7447 ${CP_FUSION_ARGS:-}
    networks: [core]
    depends_on: [router]

  recorder:
    <<: *cp
    command: cp-record --mode client --connect tcp/router:7447 --out /data/run.mcap ${CP_RECORD_ARGS:-}
    volumes:
      - ${CP_DATA:-recordings}:/data
    networks: [core]
    depends_on: [router]

networks:
  edge:
    labels: { cp-hybrid.harness: "1" }
  core:
    labels: { cp-hybrid.harness: "1" }

volumes:
  recordings:
    labels: { cp-hybrid.harness: "1" }
