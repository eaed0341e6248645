# Added by deploy/harness on top of compose.yaml (and compose.two-routers.yaml):
# - both networks internal: the containers reach each other and the host, nothing else;
# - link1: a delay forwarder for agent1 (tools/delay_proxy.py), used by the netem-delay scenario
#   when the kernel has no sch_netem (agent1 then connects through it: AGENT1_CONNECT=tcp/link1:7447).
services:
  link1:
    image: ${CP_IMAGE:-cp-hybrid:latest}
    init: true
    labels:
      cp-hybrid.harness: "1"
    command: python /opt/cp-tools/delay_proxy.py --listen 0.0.0.0:7447 --target router:7447 --control /tmp/delay_ms
    volumes:
      - ./tools:/opt/cp-tools:ro
    networks: [edge]
    depends_on: [router]

networks:
  edge:
    internal: true
  core:
    internal: true
