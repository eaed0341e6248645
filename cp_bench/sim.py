"""Simulation step rate with virtual sensors, for 6, 25 and 100 connected vehicles.

    cp-bench sim            # the table (about a minute)
    cp-bench sim --quick    # fewer steps

One core (thread pools pinned to 1; run it under ``taskset -c N`` to pin the process). Times
are this process's CPU time (``time.process_time``, libsumo runs in-process), so other load on
a shared machine does not inflate them. The shipped roundabout; beyond its six connected
vehicles, extra connected vehicles are inserted on the same looping routes (rotated so they
start all over the network) and the clock starts once all are driving. Three figures per
size, each in steps per second of 0.1 s:

If the network cannot take enough inserted vehicles, background vehicles are made connected
to reach the size (and kept topped up as vehicles leave). Per size:

* ``sumo``: libsumo step + subscription read into the vehicle table;
* ``+sensors``: plus every connected vehicle's virtual sensor (occlusion, noise);
* ``+wire``: plus building and JSON-encoding the GroundTruth and every AgentView (what cp-sim
  does per step, minus the Zenoh put).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from sim_bridge.world.sensors import SensorConfig, SensorScene, VirtualSensor  # noqa: E402
from sim_bridge.world.sumo_world import SumoWorld, scenario_sumocfg  # noqa: E402

__all__ = ["sim_benchmark", "configure", "run", "main"]


def _populate(world: SumoWorld, n_connected: int, max_wait_steps: int = 3000) -> int:
    """Insert connected vehicles until ``n_connected`` are driving; returns the count reached."""
    tr = world.traci
    loops = [r for r in tr.route.getIDList() if r.startswith("loop_")]
    if not loops:
        loops = [r for r in tr.route.getIDList() if not r.startswith("!")][:1]
    base = [list(tr.route.getEdges(r)) for r in loops]
    starts = [(b, j) for b in base for j in range(len(b)) if not b[j].startswith(":")]
    extra = max(n_connected - len(world.stations), 0)
    for k in range(extra):
        b, j = starts[k % len(starts)]
        world.insert_vehicle(f"bench{k}", b[j:] + b[:j], repeat=20, connected=True, depart_pos="random_free")
    for _ in range(max_wait_steps):
        v = world.step()
        if int(v["connected"].sum()) >= n_connected:
            break
    _top_up(world, n_connected)
    return int(world.vehicles["connected"].sum())


def _top_up(world: SumoWorld, n_connected: int) -> None:
    """If the network cannot take more inserted vehicles, make background vehicles connected."""
    v = world.vehicles
    missing = n_connected - int(v["connected"].sum())
    if missing > 0:
        for vid in v["id"][~v["connected"]][:missing]:
            world.add_connected(str(vid))
        world.vehicles = world._read()


def sim_benchmark(
    sizes=(6, 25, 100),
    steps: int = 300,
    seed: int = 1,
    sensor: SensorConfig | None = None,
    sumocfg=None,
    verbose: bool = True,
) -> list[dict]:
    """Measure steps/s for each number of connected vehicles; returns one dict per size."""
    from cp_schemas import codec
    from sim_bridge.world import wire

    cfg = sumocfg or scenario_sumocfg("roundabout")
    sensor = sensor or SensorConfig(fp_rate=0.5, loc_std=1.0)
    rows = []
    for n in sizes:
        with SumoWorld(cfg, seed=seed, connected="type:connected") as w:
            # start the clock once the six shipped vehicles have departed
            w.step(100)
            reached = _populate(w, n)
            occ_models = wire.occluder_models(w.occluders)
            sensors: dict[int, VirtualSensor] = {}
            t_sumo = t_sens = t_wire = 0.0
            n_veh, n_conn, n_bytes = [], [], 0
            n_obj: list[float] = []
            for _ in range(steps):
                a = time.process_time()
                v = w.step()
                b = time.process_time()
                obs = []
                scene = SensorScene(v)
                for i in np.flatnonzero(v["connected"]):
                    sid = int(v["station_id"][i])
                    s = sensors.get(sid)
                    if s is None:
                        s = sensors[sid] = VirtualSensor(sid, sensor, seed=seed)
                    obs.append(s.observe(scene, int(i), w.occluders, w.time_ns))
                c = time.process_time()
                n_bytes += len(codec.encode(wire.ground_truth(v, w.time_ns, w.step_count, occ_models)))
                for o in obs:
                    n_bytes += len(codec.encode(wire.agent_view(o)))
                d = time.process_time()
                t_sumo += b - a
                t_sens += c - b
                t_wire += d - c
                n_veh.append(len(v))
                n_conn.append(len(obs))
                _top_up(w, n)
                n_obj.append(float(np.mean([o.n_objects for o in obs])) if obs else 0.0)
            row = {
                "connected": n,
                "connected_reached": reached,
                "connected_mean": float(np.mean(n_conn)),
                "vehicles": float(np.mean(n_veh)),
                "objects_per_view": float(np.mean(n_obj)),
                "steps": steps,
                "sumo_steps_per_s": steps / t_sumo,
                "sensor_steps_per_s": steps / (t_sumo + t_sens),
                "wire_steps_per_s": steps / (t_sumo + t_sens + t_wire),
                "sensor_ms_per_agent": 1e3 * t_sens / max(sum(n_conn), 1),
                "bytes_per_step": n_bytes / steps,
            }
            rows.append(row)
            if verbose:
                print(f"  {n} connected: measured", file=sys.stderr)
    if verbose:
        print_table(rows)
    return rows


def print_table(rows) -> None:
    print(
        "connected | vehicles | objects/view | sumo steps/s | +sensors steps/s | +wire steps/s "
        "| sensor ms/agent | kB/step"
    )
    print("---|---|---|---|---|---|---|---")
    for r in rows:
        n = f"{r['connected']} (mean {r['connected_mean']:.1f})"
        print(
            f"{n} | {r['vehicles']:.0f} | {r['objects_per_view']:.1f} | {r['sumo_steps_per_s']:.0f} | "
            f"{r['sensor_steps_per_s']:.0f} | {r['wire_steps_per_s']:.0f} | "
            f"{r['sensor_ms_per_agent']:.3f} | {r['bytes_per_step'] / 1e3:.1f}"
        )


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sizes", default="6,25,100", help="numbers of connected vehicles")
    p.add_argument("--steps", type=int, default=300, help="measured steps per size")
    p.add_argument("--quick", action="store_true", help="100 steps per size")
    p.add_argument("--seed", type=int, default=1)


def run(args: argparse.Namespace) -> int:
    sizes = tuple(int(x) for x in args.sizes.split(","))
    sim_benchmark(sizes, steps=100 if args.quick else args.steps, seed=args.seed)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="cp-bench sim", description=__doc__.split("\n\n")[0])
    configure(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
