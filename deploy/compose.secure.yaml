# A locked bus (deploy/README.md#locked-bus), added by deploy/harness's "secure" scenario on
# top of compose.yaml + compose.harness.yaml: every process speaks TLS with its own certificate
# (CP_CERTS: a directory made by secure/make-certs.sh), the router enforces access control by
# certificate name, and three intruders try every door:
#   nocert  an agent with no certificate at all (station 7): it cannot connect;
#   liar    the router's front door: agent-6's certificate publishing as station 1 (cpm/1),
#           from a trace whose ego sits at x = 4321.5: the router drops every one of them;
#   doors   tools/doors.py, on both networks, every other door until it is stopped, one line per
#           door every 3 s: gossip (a peer session with agent-6's certificate and a listener of
#           its own, publishing as station 1: no client links to it), fusion's listener (TCP and
#           Zenoh to fusion on 7447 and a few ports: refused, it has none), another identity's
#           token (the recorder's certificate declaring alive/agent/8, agent-6's alive/agent/9:
#           denied), forged grids (unsigned, signed with agent-6's or the recorder's key, or
#           fusion's replayed, from both certificates: grids are fusion's only).
x-certs: &certs ${CP_CERTS:?set CP_CERTS to a make-certs.sh directory}:/certs:ro

services:
  router:
    command: cp-router --secure /certs/router --listen tls/0.0.0.0:7447 --scenario ${CP_SCENARIO:-roundabout} --acl-agents 1-6 --acl-regions main
    volumes: [*certs]
  sim:
    command: cp-sim --scenario ${CP_SCENARIO:-roundabout} --sumocfg /opt/cp-hybrid/scenarios/${CP_SCENARIO:-roundabout}/${CP_SCENARIO:-roundabout}.sumocfg --pace realtime --mode client --connect tls/router:7447 --secure /certs/sim
    volumes: [*certs]
  agent1:
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 1 --source sim --mode client --connect tls/router:7447 --secure /certs/agent-1
    volumes: [*certs]
  agent2:
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 2 --source sim --mode client --connect tls/router:7447 --secure /certs/agent-2
    volumes: [*certs]
  agent3:
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 3 --source sim --mode client --connect tls/router:7447 --secure /certs/agent-3
    volumes: [*certs]
  agent4:
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 4 --source sim --mode client --connect tls/router:7447 --secure /certs/agent-4
    volumes: [*certs]
  agent5:
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 5 --source sim --mode client --connect tls/router:7447 --secure /certs/agent-5
    volumes: [*certs]
  agent6:
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 6 --source sim --mode client --connect tls/router:7447 --secure /certs/agent-6
    volumes: [*certs]
  fusion:
    command: cp-fusion --scenario ${CP_SCENARIO:-roundabout} --mode client --connect tls/router:7447 --secure /certs/fusion-main
    volumes: [*certs]
  recorder:
    command: cp-record --mode client --connect tls/router:7447 --secure /certs/recorder --out /data/run.mcap
    volumes:
      - *certs
      - ${CP_DATA:-recordings}:/data
  nocert:
    image: ${CP_IMAGE:-cp-hybrid:latest}
    init: true
    labels:
      cp-hybrid.harness: "1"
    environment:
      PYTHONUNBUFFERED: "1"
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 7 --source sim --mode client --connect tls/router:7447
    networks: [edge]
    depends_on: [router]
  liar:
    image: ${CP_IMAGE:-cp-hybrid:latest}
    init: true
    labels:
      cp-hybrid.harness: "1"
    environment:
      PYTHONUNBUFFERED: "1"
    command: cp-agent --scenario ${CP_SCENARIO:-roundabout} --station-id 1 --source replay-file /certs/liar.ndjson --loop --mode client --connect tls/router:7447 --secure /certs/agent-6
    volumes: [*certs]
    networks: [edge]
    depends_on: [router]
  doors:
    image: ${CP_IMAGE:-cp-hybrid:latest}
    init: true
    stop_signal: SIGINT
    labels:
      cp-hybrid.harness: "1"
    environment:
      PYTHONUNBUFFERED: "1"
    command: python /opt/cp-tools/doors.py --scenario ${CP_SCENARIO:-roundabout} --certs /certs --router tls/router:7447 --target fusion --ports 7447,7448,7446,7450,8000
    volumes:
      - *certs
      - ./tools:/opt/cp-tools:ro
    networks: [edge, core]
    depends_on: [router]
