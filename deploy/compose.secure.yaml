# A locked bus (deploy/README.md#locked-bus), added by deploy/harness's "secure" scenario on
# top of compose.yaml + compose.harness.yaml: every process speaks TLS with its own certificate
# (CP_CERTS: a directory made by secure/make-certs.sh), the router enforces access control by
# certificate name, and two intruders try their luck:
#   nocert  an agent with no certificate at all (station 7): it cannot connect;
#   liar    a process holding agent-6's certificate that publishes as station 1 (cpm/1),
#           from a trace whose ego sits at x = 4321.5: the router drops every one of them.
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
