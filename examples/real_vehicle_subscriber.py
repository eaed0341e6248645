"""The real vehicle gets the fused grid back: subscribe to ``cp/<s>/grid/<region>`` and print
the fused occupancy around the vehicle.

    python examples/real_vehicle_subscriber.py --station-id 42 --connect tcp/127.0.0.1:7447 --mode client

The vehicle's position is taken from its own CPMs on ``cp/<s>/cpm/<station-id>`` (what the
adapter published), or fixed with ``--at X,Y`` (map frame metres). Each grid prints as a small
map centred on the vehicle: '#' p >= 0.7 (occupied), '.' p <= 0.3 (free), ' ' unknown, 'o' the
vehicle itself, and the most occupied cell within --radius.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from cp_schemas import cli, keys, models
from cp_schemas.bus import Bus, bus_config_from_args
from cp_schemas.grids import array_from_grid


def occupancy_near(grid: models.FoxgloveGrid, x: float, y: float, radius: float) -> tuple[np.ndarray, float, float]:
    """The occupancy window around (x, y): (array [row, col] with row = +y, origin_x, origin_y)."""
    p = array_from_grid(grid, "occupancy")
    res = grid.cell_size.x
    ox, oy = grid.pose.position.x, grid.pose.position.y
    c0 = int(np.floor((x - radius - ox) / res))
    r0 = int(np.floor((y - radius - oy) / res))
    n = int(np.ceil(2 * radius / res))
    rows = slice(max(r0, 0), max(min(r0 + n, p.shape[0]), 0))
    cols = slice(max(c0, 0), max(min(c0 + n, p.shape[1]), 0))
    return p[rows, cols], ox + cols.start * res, oy + rows.start * res


def render(win: np.ndarray, wx: float, wy: float, res: float, x: float, y: float, step: int) -> str:
    lines = []
    for r in range(win.shape[0] - 1, -1, -step):  # north at the top
        row = ""
        for c in range(0, win.shape[1], step):
            cx, cy = wx + (c + 0.5) * res, wy + (r + 0.5) * res
            if abs(cx - x) < res * step / 2 + 1e-9 and abs(cy - y) < res * step / 2 + 1e-9:
                row += "o"
                continue
            p = float(win[r : r + step, c : c + step].max())
            row += "#" if p >= 0.7 else "." if p <= 0.3 and float(win[r : r + step, c : c + step].min()) <= 0.3 else " "
        lines.append(row)
    return "\n".join(lines)


def _parse_at(p: argparse.ArgumentParser, text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        p.error(f"--at {text!r}: give X,Y in map-frame metres (a negative X as --at=-40,-40)")
    return x, y


@cli.entry_point("real_vehicle_subscriber")
def main(argv: list[str] | None = None) -> int:
    p = cli.parser("real_vehicle_subscriber", __doc__.split("\n\n")[0])
    p.add_argument("--station-id", type=int, default=None, help="follow this station's own CPMs")
    p.add_argument("--at", default=None, metavar="X,Y", help="fixed position instead (map frame)")
    p.add_argument("--region", default="main")
    p.add_argument("--radius", type=float, default=15.0, help="metres around the vehicle")
    p.add_argument("--count", type=int, default=0, help="stop after this many grids (0: run on)")
    p.add_argument("--no-map", action="store_true", help="only the one-line summary per grid")
    args = p.parse_args(argv)
    if args.station_id is None and args.at is None:  # note: negative X: write --at=-40,-40
        p.error("give --station-id N (follow the vehicle's CPMs) or --at X,Y (a fixed position)")
    pos = _parse_at(p, args.at) if args.at else None
    log = cli.setup_logging(args.log_level, "real-subscriber")
    stop = cli.stop_event()
    with Bus(bus_config_from_args(args)) as bus:
        grids = bus.subscribe(keys.grid(args.scenario, args.region), maxsize=10)
        own = (
            bus.subscribe(keys.cpm(args.scenario, args.station_id), maxsize=100)
            if args.station_id is not None
            else None
        )
        log.info("waiting for grids on %s", keys.grid(args.scenario, args.region))
        n = 0
        told_unknown = False
        while not stop.is_set() and (args.count == 0 or n < args.count):
            if own is not None:
                for r in own.drain():
                    if isinstance(r.msg, models.CPM):
                        if pos is None:
                            log.info("vehicle position known from station %d's CPMs", args.station_id)
                        pos = (r.msg.originating_vehicle.x, r.msg.originating_vehicle.y)
            r = grids.get(timeout=0.2)
            if r is None or not isinstance(r.msg, models.FusedGrid):
                if r is not None:
                    log.warning("bad grid: %s", r.rejected)
                continue
            if pos is None:
                if not told_unknown:  # said once, not at the grid rate
                    log.info("grid received; vehicle position not known yet (no CPM of station %d)", args.station_id)
                    told_unknown = True
                continue
            g = r.msg.grid
            win, wx, wy = occupancy_near(g, pos[0], pos[1], args.radius)
            n += 1
            age_ms = (time.time_ns() - r.msg.header.generation_time_ns) / 1e6
            if win.size == 0:
                print(
                    f"grid seq={r.msg.header.seq}: vehicle at ({pos[0]:.1f}, {pos[1]:.1f}) is outside the grid",
                    flush=True,
                )
                continue
            k = np.unravel_index(int(np.argmax(win)), win.shape)
            res = g.cell_size.x
            hx, hy = wx + (k[1] + 0.5) * res, wy + (k[0] + 0.5) * res
            print(
                f"grid seq={r.msg.header.seq} age={age_ms:.0f} ms agents={r.msg.header.agents} "
                f"vehicle=({pos[0]:.1f}, {pos[1]:.1f}) within {args.radius:g} m: "
                f"occupied={int((win >= 0.7).sum())} free={int((win <= 0.3).sum())} cells, "
                f"max p={float(win.max()):.2f} at ({hx:.1f}, {hy:.1f})",
                flush=True,
            )
            if not args.no_map:
                print(render(win, wx, wy, res, pos[0], pos[1], step=max(1, int(round(1.0 / res)))), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
