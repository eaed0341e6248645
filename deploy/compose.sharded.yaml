# Region sharding across two meshed routers, on top of compose.yaml and compose.two-routers.yaml:
#   CP_AGENT_ARGS="--zone-m 10" AGENT4_CONNECT=tcp/router-b:7447 AGENT5_CONNECT=tcp/router-b:7447 \
#   AGENT6_CONNECT=tcp/router-b:7447 \
#   docker compose -f compose.yaml -f compose.two-routers.yaml -f compose.sharded.yaml up
# - agents publish zone-routed CPMs (cp-agent --zone-m, via CP_AGENT_ARGS); agents 1-3 connect to
#   router A, 4-6 to router B (AGENTn_CONNECT);
# - fusion-west owns the west half of the map [-100, 0] x [-100, 100] and runs behind router A,
#   fusion-east the east half [0, 100] x [-100, 100] behind router B; each subscribes only to the
#   zones within --overlap-m of its tile (CP_SHARD_OVERLAP_M, default 55: >= the sensor range,
#   cp-sim's default 50 m, plus slack; the harness runs cp-sim --range 30 with 32);
# - fusion (behind B) is one server over the whole map, cp-fusion's default 400 x 0.5 m grid
#   centred on 0: the reference. The shards follow its steps (--follow main: same fusion times,
#   the CPMs each of its grids names that the shard hears), so their tiles stitched together
#   (cp-log stitch) can be set beside its grid step for step.
# deploy/harness's `sharded` scenario runs this and checks it.
x-shard: &shard
  image: ${CP_IMAGE:-cp-hybrid:latest}
  init: true
  stop_signal: SIGINT
  labels:
    cp-hybrid.harness: "1"
  environment:
    CP_SCENARIO: ${CP_SCENARIO:-roundabout}
    PYTHONUNBUFFERED: "1"
  networks: [core]

services:
  fusion-west:
    <<: *shard
    command: cp-fusion --scenario ${CP_SCENARIO:-roundabout} --region west --tile=-100,-100,0,100 --overlap-m ${CP_SHARD_OVERLAP_M:-55} --zone-m 10 --resolution 0.5 --follow main ${CP_FUSION_ARGS:-} --mode client --connect tcp/router-a:7447
    depends_on: [router]

  fusion-east:
    <<: *shard
    command: cp-fusion --scenario ${CP_SCENARIO:-roundabout} --region east --tile=0,-100,100,100 --overlap-m ${CP_SHARD_OVERLAP_M:-55} --zone-m 10 --resolution 0.5 --follow main ${CP_FUSION_ARGS:-} --mode client --connect tcp/router-b:7447
    depends_on: [router-b]
