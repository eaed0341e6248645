# Two meshed Zenoh routers: agents and the simulator behind router A (the base file's `router`,
# alias router-a), fusion and recorder behind router B; B connects to A.
#   docker compose -f compose.yaml -f compose.two-routers.yaml up
# Data published behind A reaches subscribers behind B only through the A<->B link.
# (Compose merges network lists, so `router` stays on `core` too; deploy/harness's two-routers
# scenario disconnects it from `core` to prove that fusion's data crosses the B link.)
services:
  router:
    command: cp-router --listen tcp/0.0.0.0:7447 --bus.zenoh-config /etc/cp-hybrid/routers/router-a.json5 --scenario ${CP_SCENARIO:-roundabout}

  router-b:
    image: ${CP_IMAGE:-cp-hybrid:latest}
    init: true
    stop_signal: SIGINT
    labels:
      cp-hybrid.harness: "1"
    command: cp-router --listen tcp/0.0.0.0:7447 --bus.zenoh-config /etc/cp-hybrid/routers/router-b.json5 --scenario ${CP_SCENARIO:-roundabout}
    volumes:
      - ./routers:/etc/cp-hybrid/routers:ro
    networks: [edge, core]
    depends_on: [router]

  fusion:
    command: cp-fusion --scenario ${CP_SCENARIO:-roundabout} --mode client --connect tcp/router-b:7447 ${CP_FUSION_ARGS:-}
    depends_on: [router-b]

  recorder:
    command: cp-record --mode client --connect tcp/router-b:7447 --out /data/run.mcap ${CP_RECORD_ARGS:-}
    depends_on: [router-b]
