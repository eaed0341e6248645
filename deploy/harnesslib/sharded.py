"""The `sharded` scenario: two fusion shards behind two meshed routers (compose.sharded.yaml).

Agents 1-3 behind router A, 4-6 behind router B, all on zone-routed CPM keys; fusion-west
(behind A) and fusion-east (behind B) own the two halves of the map and follow the steps of
one server over the whole map (fusion, behind B). The host adds two marker stations deep in
one tile each. From the grids the host receives behind B and the CPMs in the recorder's log
(their keys name their zones): both shards publish; every CPM a shard fused came
through a zone near its tile, and the CPMs the single server fused that a shard left out all
came from zones away from it; each marker is fused by its tile's shard and the single server,
never by the other shard; the two tiles stitched together are set beside the single server's
grid, step for step, and every cell where they differ must lie within reach of an agent whose
particle filter the shard started later than the single server (``_compare``).
"""

from __future__ import annotations

import time
from collections import defaultdict
from pathlib import Path

from .base import AGENTS, SCENARIO, Fail
from .build import Harness
from .stack import Probe, stop_recorder_and_read

TILES = {"west": (-100.0, -100.0, 0.0, 100.0), "east": (0.0, -100.0, 100.0, 100.0)}
RANGE_M = 30.0  # cp-sim --range: the agents' sensor range (checked against the recorded CPMs)
OVERLAP_M = 32.0  # the shards' --overlap-m: the sensor range + the localisation's slack
ZONE_M = 10.0
MIN_AGREEMENT = 0.99  # of the cells on the map, stitched tiles == the single server's (see _compare)
MARKERS = {90: (90.0, -90.0, "east"), 91: (-90.0, 90.0, "west")}
"""Stations the host adds on zone keys, deep in one tile: only that tile's shard may fuse them."""
ENV = {
    "CP_AGENT_ARGS": f"--zone-m {ZONE_M:g}",
    "CP_SIM_ARGS": f"--range {RANGE_M:g}",
    "CP_SHARD_OVERLAP_M": f"{OVERLAP_M:g}",
    # the shards and the single server alike: the cross-agent box consensus moves an agent by
    # other agents' boxes of it, also by agents outside a shard's zones, so tiles are exact at the
    # seams only for the tile-local models (docs/scale-out.md); this scenario checks exactness
    "CP_FUSION_ARGS": "--object-consensus off",
    **{f"AGENT{i}_CONNECT": "tcp/router-b:7447" for i in AGENTS[3:]},
}


def _cpm_zones(path: Path) -> tuple[dict, dict, float]:
    """From the recorder's log, by (station, seq, stamp): each CPM's zone (None: a plain key)
    and reported position; and the largest sensor range any CPM states."""
    from mcap.reader import make_reader

    from cp_schemas import codec, keys, models

    zone: dict[tuple[int, int, int], tuple[int, int] | None] = {}
    where: dict[tuple[int, int, int], tuple[float, float]] = {}
    reach = 0.0
    prefix = f"cp/{SCENARIO}/cpm/"
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if not channel.topic.startswith(prefix):
                continue
            m = codec.decode(models.CPM, message.data)
            ref = (m.header.station_id, m.header.seq, m.header.generation_time_ns)
            zone[ref] = keys.parse(channel.topic).zone
            where[ref] = (m.originating_vehicle.x, m.originating_vehicle.y)
            reach = max([reach, *(s.range_m for s in m.sensors)])
    return zone, where, reach


def _by_region(msgs: list) -> dict[str, dict[int, object]]:
    """The fused grids the host received, per region, by fusion time."""
    grids: dict[str, dict[int, object]] = defaultdict(dict)
    for m in msgs:
        grids[m.header.region][m.header.generation_time_ns] = m
    return grids


def _publish_markers(probe: Probe, seconds: float) -> None:
    """The marker stations' CPMs at 10 Hz from the host (behind router B), with liveliness."""
    from cp_schemas import keys, models

    for sid in MARKERS:
        probe.bus.declare_alive(SCENARIO, "agent", sid)
    time.sleep(0.5)
    for seq in range(int(seconds * 10)):
        for sid, (x, y, _owner) in MARKERS.items():
            cpm = models.CPM(
                header=models.Header(station_id=sid, generation_time_ns=time.time_ns(), seq=seq),
                originating_vehicle=models.OriginatingVehicle(x=x, y=y, x_std=0.2, y_std=0.2),
                sensors=[models.SensorInfo(range_m=RANGE_M)],
            )
            probe.bus.publish(keys.cpm(SCENARIO, sid, keys.zone_of(x, y, ZONE_M)), cpm)
        probe.pump()
        time.sleep(0.1)


def _markers(grids: dict) -> list[str]:
    """Each marker fused by the single server and its tile's shard, never by the other shard."""
    bad = []
    for sid, (_x, _y, owner) in MARKERS.items():
        for region in ("main", *TILES):
            fused = any(sid in g.header.agents for g in grids[region].values())
            if fused != (region in ("main", owner)):
                bad.append(f"station {sid} (in the {owner} tile) {'fused' if fused else 'not fused'} by {region}")
    return bad


def _routing(zone: dict, grids: dict) -> tuple[dict[str, str], list[str]]:
    """Per shard, what it fused and left out against the single server; the violations."""
    from cp_schemas.geometry import tiles

    out, bad = {}, []
    for region, tile in TILES.items():
        near = set(tiles.zones_near(tile, OVERLAP_M, ZONE_M))
        used = left = 0
        for t, g in grids[region].items():
            refs = {(i.station_id, i.seq, i.generation_time_ns) for i in g.header.inputs}
            far = [r for r in refs if zone.get(r) not in near]
            if far:
                bad.append(f"{region} fused {len(far)} CPMs from zones away from its tile, e.g. {far[0]}")
            main = grids["main"].get(t)
            if main is None:
                continue
            named = {(i.station_id, i.seq, i.generation_time_ns) for i in main.header.inputs}
            missed = [r for r in named - refs if zone.get(r) in near]
            if missed:
                bad.append(f"{region} left out {len(missed)} CPMs from zones near its tile at {t}")
            used += len(refs)
            left += len(named - refs)
        out[region] = f"{len(grids[region])} grids, {used} CPMs fused, {left} of the single server's left out (far)"
    return out, bad


def _late(grids: dict) -> dict[str, set[int]]:
    """Per shard, the agents whose particle filter it started after the single server did (it
    heard them first later, when they came near its tile): their estimates, and the cells their
    views fill, may differ from the single server's from then on."""
    first: dict[str, dict[int, int]] = {}
    for region, by_t in grids.items():
        first[region] = {}
        for t in sorted(by_t):
            for sid in by_t[t].header.agents:
                first[region].setdefault(sid, t)
    return {r: {sid for sid, t in first[r].items() if t > first["main"].get(sid, t)} for r in TILES}


def _compare(grids: dict, where: dict) -> tuple[int, int, float, int]:
    """Steps all three fused, with agents in them: (steps, steps equal bit for bit, fraction
    of equal cells, cells that differ away from every late-started agent's reach).

    A shard fuses a cell as the single server does when it holds the same agents with the same
    filters; where they differ, the cause must be an agent the shard started later (``_late``),
    so every differing cell must lie within reach of such an agent's reported position."""
    import numpy as np

    from cp_schemas import grids as g
    from cp_schemas.geometry import tiles

    late = _late(grids)
    steps = equal = same = cells = unexplained = 0
    for t, main in grids["main"].items():
        parts = [grids[r].get(t) for r in TILES]
        if any(p is None for p in parts) or not main.header.agents:
            continue
        spec, canvas = tiles.stitch(
            [
                (g.spec_of_grid(p.grid), TILES[r], g.stored_array(p.grid).astype(np.float32))
                for r, p in zip(TILES, parts)
            ]
        )
        ref = g.stored_array(main.grid).astype(np.float32)
        if spec != g.spec_of_grid(main.grid):
            raise Fail(f"the stitched tiles cover {spec.extent}, the single server {g.spec_of_grid(main.grid).extent}")
        differ = canvas != ref
        steps, equal = steps + 1, equal + (not differ.any())
        same, cells = same + int(np.count_nonzero(~differ)), cells + ref.size
        if differ.any():
            rows, cols = np.nonzero(differ)
            x = spec.origin_x + (cols + 0.5) * spec.resolution
            y = spec.origin_y + (rows + 0.5) * spec.resolution
            near = np.zeros(x.shape, dtype=bool)
            owner = np.where(x < TILES["west"][2], "west", "east")
            for i in main.header.inputs:
                xy = where.get((i.station_id, i.seq, i.generation_time_ns))
                for region in TILES:
                    if xy is not None and i.station_id in late[region]:
                        d2 = (x - xy[0]) ** 2 + (y - xy[1]) ** 2
                        near |= (owner == region) & (d2 <= OVERLAP_M**2)
            unexplained += int(np.count_nonzero(~near))
    return steps, equal, same / cells if cells else 0.0, unexplained


def scn_sharded(h: Harness) -> str:
    """Two shards behind two routers: each hears only the zones near its tile; stitched, they
    give the single server's grid."""
    s = h.stack("sharded", extra_files=["compose.two-routers.yaml", "compose.sharded.yaml"], env=ENV)
    s.up("router", "router-b", "sim", "fusion", "fusion-west", "fusion-east", "recorder")
    probe = h.probe(s, "router-b", "core")
    probe.grid_msgs = []  # behind B: west's grids reach it over the A-B link
    try:
        h.wait_grids(s, probe, set(), timeout=90, services=["fusion", "fusion-west", "fusion-east"])
        s.up(*[f"agent{i}" for i in AGENTS])
        dt = h.wait_grids(s, probe, set(AGENTS), timeout=150, services=["fusion", "fusion-west", "agent4"])
        _publish_markers(probe, 12)
        probe.collect(3)
    finally:
        probe.close()
    stop_recorder_and_read(h, s)
    zone, where, reach = _cpm_zones(h.work / f"{s.project}.mcap")
    grids = _by_region(probe.grid_msgs)
    if reach > OVERLAP_M:
        raise Fail(f"the agents' sensors reach {reach:g} m, beyond the shards' overlap {OVERLAP_M:g} m")
    lacking = [r for r in ("main", *TILES) if not grids.get(r)]
    if lacking:
        raise Fail(f"no fused grids from {lacking} reached the host\n" + s.dump_logs(["fusion-west", "fusion-east"]))
    routing, bad = _routing(zone, grids)
    bad += _markers(grids)
    if any(z is None for z in zone.values()):
        bad.append("some CPMs came on plain keys, not zone-routed ones")
    steps, equal, agree, unexplained = _compare(grids, where)
    late = _late(grids)
    detail = (
        f"all six agents fused after {dt:.1f} s; west: {routing['west']}; east: {routing['east']}; "
        "the host's marker stations only in their own tile's shard; "
        f"stitched vs single server over {steps} steps: {equal} equal bit for bit, {100 * agree:.3f} % of cells "
        f"equal, {unexplained} differing cells away from the agents a shard started late "
        f"(west {sorted(late['west'])}, east {sorted(late['east'])})"
    )
    if unexplained:
        bad.append(f"{unexplained} cells differ from the single server's away from any late-started agent")
    if bad or steps < 20 or agree < MIN_AGREEMENT or not equal:
        raise Fail(f"{detail}; {'; '.join(bad[:5]) or 'too few steps or too little agreement'}")
    return detail
