"""Region sharding: tiles fused apart give the single server's grid, bit for bit; zone keys route."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from conftest import console

from cp_bench.scenes import synthetic_scene
from cp_fusion_server import adapters
from cp_fusion_server.core import FusionCore, GridSpec
from cp_fusion_server.presets import paper_config
from cp_schemas import codec, keys, models
from cp_schemas.bus import Bus, BusConfig
from cp_schemas.geometry import tiles

MAP = (0.0, 0.0, 120.0, 80.0)
RES = 0.2
RANGE = 20.0
OVERLAP = RANGE + 2.0  # the sensor range plus the localisation's slack
ZONE = 10.0
BUILDINGS = [
    models.Occluder(occluder_id=f"b{i}", points=[(x, y), (x + 6, y), (x + 6, y + 4), (x, y + 4)])
    for i, (x, y) in enumerate([(20, 20), (58, 38), (61, 10), (95, 55), (30, 60)])
]


def _scene(step: int) -> list:
    """30 agents over the map, each with a 20 m all-round sensor and the vehicles near it."""
    spec = GridSpec.from_region(*MAP, RES)
    agents = synthetic_scene(spec, 30, n_objects=15, sensor_range=RANGE, seed=7, t_ns=step * 100_000_000)
    for a in agents:
        a.sensors = [(2 * math.pi, RANGE, 0.0, 0.0, 0.0)]
    return agents


def _core(spec: GridSpec) -> FusionCore:
    return FusionCore(paper_config(grid=spec, seed=11), static_occluders=adapters.static_map(spec, BUILDINGS))


def _routed(agents: list, tile: tiles.Tile) -> list:
    """The agents a tile's server hears: those whose reported position is in a zone it subscribes to."""
    near = set(tiles.zones_near(tile, OVERLAP, ZONE))
    return [a for a in agents if keys.zone_of(a.x, a.y, ZONE) in near]


@pytest.mark.parametrize("layout", [(2, 1), (2, 2), (3, 2)])
def test_union_of_tiles_equals_the_single_server_bit_for_bit(layout):
    whole = GridSpec.from_region(*MAP, RES)
    single = _core(whole)
    parts = tiles.split(MAP, *layout)
    shards = [(_core(tiles.tile_grid_spec(t, OVERLAP, RES)), t) for t in parts]
    for step in range(3):  # several steps: the particle filters carry state between them
        agents = _scene(step)
        t_ns = step * 100_000_000
        ref = single.step(t_ns, agents)
        outs = [(core.spec, tile, core.step(t_ns, _routed(agents, tile))) for core, tile in shards]
        assert all(len(o.station_ids) < len(agents) for _s, _t, o in outs)  # each hears only its part
        spec, prob = tiles.stitch([(s, t, o.probability) for s, t, o in outs])
        _, unc = tiles.stitch([(s, t, o.uncertain.astype(np.float32)) for s, t, o in outs])
        assert spec == whole
        assert np.array_equal(prob, ref.probability.astype(np.float32))  # bit for bit, every cell
        assert np.array_equal(unc, ref.uncertain.astype(np.float32))
        assert 0.05 < float(np.mean(ref.probability != 0.5)) < 0.95  # a scene with evidence and gaps


def test_an_agent_a_shard_started_late_differs_only_within_its_reach():
    """docs/scale-out.md, condition 2: a shard that first hears an agent at a later step than the
    single server (the agent came near its tile) starts that agent's particle filter then; from
    then on the union differs from the single server's grid, though both fuse the same CPMs, and
    only in the cells within that agent's reach. The other tile stays exact."""
    whole = GridSpec.from_region(*MAP, RES)
    single = _core(whole)
    west, east = tiles.split(MAP, 2, 1)
    shards = [(_core(tiles.tile_grid_spec(t, OVERLAP, RES)), t) for t in (west, east)]
    deep = [a for a in _scene(0) if a.x > east[0] + OVERLAP + ZONE]  # only the east shard hears it
    late = deep[0].station_id
    differing = 0
    for step in range(4):
        t_ns = step * 100_000_000
        agents = _scene(step)
        ref = single.step(t_ns, agents).probability.astype(np.float32)
        outs = []
        for core, t in shards:
            heard = [a for a in _routed(agents, t) if step >= 2 or a.station_id != late]
            outs.append((core.spec, t, core.step(t_ns, heard).probability))
        _, prob = tiles.stitch(outs)
        if step < 2:
            continue  # the east shard has not heard the agent yet: its inputs differ (condition 1)
        differ = prob != ref
        rows, cols = np.nonzero(differ)
        x = whole.origin_x + (cols + 0.5) * RES
        y = whole.origin_y + (rows + 0.5) * RES
        a = next(a for a in agents if a.station_id == late)
        assert np.all(np.hypot(x - a.x, y - a.y) <= OVERLAP), "a cell differs away from the late agent"
        assert np.all(x >= east[0])  # the west tile, which never heard the agent, is exact
        differing += int(differ.sum())
    assert differing > 0  # same CPMs, yet not bit for bit: the filter started later


def test_without_the_overlap_the_seams_differ():
    """The check above can fail: tiles not grown by the sensor range miss agents across the seam."""
    whole = GridSpec.from_region(*MAP, RES)
    ref = _core(whole).step(0, _scene(0))
    outs = []
    for t in tiles.split(MAP, 2, 2):
        core = _core(tiles.tile_grid_spec(t, 0.0, RES))
        outs.append(
            (
                core.spec,
                t,
                core.step(0, [a for a in _scene(0) if t[0] <= a.x < t[2] and t[1] <= a.y < t[3]]).probability,
            )
        )
    _, prob = tiles.stitch(outs)
    assert not np.array_equal(prob, ref.probability.astype(np.float32))


def test_tiles_must_share_the_lattice():
    with pytest.raises(ValueError, match="lattice"):
        tiles.tile_grid_spec((0.0, 0.0, 10.05, 10.0), 0.0, RES)
    with pytest.raises(ValueError):
        tiles.parse_tile("0,0,-1,5")


def _cpm(sid: int, x: float, y: float, seq: int) -> models.CPM:
    return models.CPM(
        header=models.Header(station_id=sid, generation_time_ns=time.time_ns(), seq=seq),
        originating_vehicle=models.OriginatingVehicle(x=x, y=y, x_std=0.2, y_std=0.2),
        sensors=[models.SensorInfo(range_m=RANGE)],
    )


def test_sharded_servers_hear_only_the_agents_near_their_tile(router, procs):
    """Two cp-fusion shards on a real router: agents publishing on zone keys reach only the shards
    whose tile they can see into; an agent on a plain key still reaches every shard."""
    common = ["--scenario", "shard", "--connect", router, "--mode", "client"]
    west, east = tiles.split(MAP, 2, 1)
    for name, t in (("west", west), ("east", east)):
        procs.start(
            console("cp-fusion"),
            *common,
            "--region",
            name,
            "--tile",
            ",".join(f"{v:g}" for v in t),
            "--overlap-m",
            f"{OVERLAP:g}",
            "--zone-m",
            f"{ZONE:g}",
            "--resolution",
            "0.5",
            "--clock",
            "wall",
            name=name,
        )
    placed = {1: (10.0, 40.0), 2: (55.0, 40.0), 3: (65.0, 40.0), 4: (110.0, 40.0)}  # 2, 3: near the seam at 60
    with Bus(BusConfig(mode="client", connect=[router])) as bus:
        grids = bus.subscribe(keys.all_of("shard", "grid"), maxsize=10000)
        watch = bus.watch_alive("shard", role="fusion")
        deadline = time.monotonic() + 30
        while len(watch.alive_idents("fusion")) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        for sid in [*placed, 9]:  # stations with a liveliness token, as cp-agent declares (fusion admits only those)
            bus.declare_alive("shard", "agent", sid)
        time.sleep(0.5)
        for seq in range(30):
            for sid, (x, y) in placed.items():
                bus.publish(keys.cpm("shard", sid, keys.zone_of(x, y, ZONE)), _cpm(sid, x, y, seq))
            bus.publish(keys.cpm("shard", 9), _cpm(9, 30.0, 70.0, seq))  # no zone: everyone hears it
            time.sleep(0.05)
        time.sleep(0.5)
        heard: dict[str, set[int]] = {}
        for r in grids.drain():
            assert r.msg is not None, r.rejected
            heard.setdefault(r.msg.header.region, set()).update(r.msg.header.agents)
            assert r.msg.header.tile == list(west if r.msg.header.region == "west" else east)
    assert heard["west"] == {1, 2, 3, 9} and heard["east"] == {2, 3, 4, 9}, heard


def test_cp_log_stitch_writes_one_grid_per_step_from_that_steps_tiles_only(tmp_path):
    """Two shards and an unsharded server in one log, the shards' grids of different steps
    interleaved as a live log has them (west runs a step ahead of east), east missing the last
    step and repeating one: cp-log stitch writes exactly one grid per step with both tiles,
    each equal to the single server's grid of that same step, drops the step without east's
    tile and says so, and leaves the unsharded region out."""
    import subprocess

    from cp_schemas import grids
    from sim_bridge.mcap_io import reader
    from sim_bridge.mcap_io.writer import LogWriter

    steps = 4
    whole = GridSpec.from_region(*MAP, RES)
    single = _core(whole)
    west, east = tiles.split(MAP, 2, 1)
    shards = {r: (_core(tiles.tile_grid_spec(t, OVERLAP, RES)), t) for r, t in (("west", west), ("east", east))}
    out: dict[tuple[str, int], bytes] = {}
    ref = {}
    for step in range(steps):
        t_ns = (step + 1) * 100_000_000
        agents = _scene(step)
        whole_out = single.step(t_ns, agents)
        ref[t_ns] = whole_out.probability
        out[("main", t_ns)] = codec.encode(adapters.fused_grid_msg(whole_out, "main", step, "reset"))
        for r, (core, t) in shards.items():
            msg = adapters.fused_grid_msg(
                core.step(t_ns, _routed(agents, t)), r, step, "reset", encoding="u8+zstd", tile=t
            )
            out[(r, t_ns)] = codec.encode(msg)
    stamps = sorted(ref)
    order = [("main", stamps[0]), ("west", stamps[0]), ("west", stamps[1]), ("east", stamps[0])]
    order += [("main", stamps[1]), ("west", stamps[2]), ("east", stamps[1]), ("east", stamps[1])]  # east repeats
    order += [("west", stamps[3]), ("east", stamps[2]), ("main", stamps[2])]  # no east grid of the last step
    log = tmp_path / "shards.mcap"
    with LogWriter(log) as w:
        for k, (region, t_ns) in enumerate(order):
            w.record(keys.grid("shard", region), out[(region, t_ns)], 1000 + k)
    dst = tmp_path / "stitched.mcap"
    res = subprocess.run([console("cp-log"), "stitch", str(log), "-o", str(dst)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "3 stitched grids, one per step with every tile (shard: east+west)" in res.stdout, res.stdout
    assert "1 steps dropped: a tile missing (steps missed per region: east 1)" in res.stdout, res.stdout
    assert "1 repeated grids of a step" in res.stdout and "no tile: region main" in res.stdout, res.stdout
    stitched = [m for _k, m, _l, _p in reader.iter_models(dst) if isinstance(m, models.FusedGrid)]
    assert [m.header.generation_time_ns for m in stitched] == stamps[:3]
    for m in stitched:
        assert m.header.region == "stitched" and grids.spec_of_grid(m.grid) == whole
        q = grids.quantize(ref[m.header.generation_time_ns], "probability_u8")
        assert np.array_equal(grids.stored_array(m.grid), q)  # that step's single-server grid, every cell
    assert not np.array_equal(ref[stamps[0]], ref[stamps[1]])  # steps differ: a mix would be caught


def test_cp_log_stitch_says_why_when_no_step_has_every_tile(tmp_path):
    """Shards stamping grids with their own clock (--fusion-stamp now) share no step: nothing
    is stitched, exit 1, and the output names the flag."""
    import subprocess

    from sim_bridge.mcap_io.writer import LogWriter

    log = tmp_path / "now.mcap"
    with LogWriter(log) as w:
        for k, t in enumerate(tiles.split(MAP, 2, 1)):
            core = _core(tiles.tile_grid_spec(t, OVERLAP, RES))
            msg = adapters.fused_grid_msg(core.step(1000 + k, _routed(_scene(0), t)), f"r{k}", 1, "reset", tile=t)
            w.record(keys.grid("shard", f"r{k}"), codec.encode(msg), 1000 + k)
    res = subprocess.run(
        [console("cp-log"), "stitch", str(log), "-o", str(tmp_path / "out.mcap")], capture_output=True, text=True
    )
    assert res.returncode == 1, res.stdout + res.stderr
    assert "0 stitched grids" in res.stdout and "2 steps dropped" in res.stdout, res.stdout
    assert "--fusion-stamp sim-step" in res.stdout, res.stdout
