# Publish the router's port on the host, so processes on other hosts (a real vehicle, a second
# fusion server, Foxglove bridges, cp-listen) can connect:  tcp/<this host>:${CP_ROUTER_PORT:-7447}
#   docker compose -f compose.yaml -f compose.publish.yaml up
services:
  router:
    ports:
      - "${CP_ROUTER_BIND:-0.0.0.0}:${CP_ROUTER_PORT:-7447}:7447"
