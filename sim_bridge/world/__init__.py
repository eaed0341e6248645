"""SUMO world for cp-hybrid: libsumo co-simulation, virtual sensors and ground truth.

* `conversions` — SUMO angle/front-bumper <-> map-frame yaw/centre (pure numpy).
* `sumo_world.SumoWorld` — one in-process libsumo simulation, batch reads via subscriptions.
* `sensors` — per-agent virtual sensors (FoV, range, occlusion, noise, false positives).
* `truth` — ground truth per step and the rasterized occupancy grid.
* `occluders` — the scenario's static occluders from its files, without running SUMO.
* `wire` — arrays -> cp_schemas models (AgentView, GroundTruth, Clock).
"""
