"""One SUMO simulation in this process (libsumo), read in batches through subscriptions.

    world = SumoWorld("scenarios/roundabout/roundabout.sumocfg", seed=1, connected="type:connected")
    world.step()                       # advances one step
    v = world.vehicles                 # structured array, sim_bridge.world.state.VEHICLE_DTYPE
    world.occluders.polygons           # list of (k, 2) arrays from the scenario's <poly> shapes

libsumo allows one simulation per process: a second SumoWorld closes the first.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from .box_reader import BoxReader
from .conversions import centre_to_front, front_to_centre, sumo_angle_to_yaw, wrap_angle, yaw_to_sumo_angle
from .sensors import Occluders
from .state import TRUE_ID_MAX, VEHICLE_DTYPE

__all__ = ["SumoWorld", "ConnectedSpec", "parse_connected", "SCENARIOS", "scenario_sumocfg"]

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = Path(os.environ.get("CP_SCENARIOS_DIR") or REPO / "scenarios")
"""Shipped scenarios: the checkout's scenarios/ folder, or $CP_SCENARIOS_DIR (installed images)."""

_ACTIVE: SumoWorld | None = None


def scenario_sumocfg(name: str) -> Path:
    """Path of a shipped scenario's .sumocfg (scenarios/<name>/<name>.sumocfg)."""
    p = SCENARIOS / name / f"{name}.sumocfg"
    if not p.is_file():
        cands = sorted((SCENARIOS / name).glob("*.sumocfg")) if (SCENARIOS / name).is_dir() else []
        if not cands:
            raise FileNotFoundError(
                f"no shipped scenario {name!r} (looked for {p}; set CP_SCENARIOS_DIR or pass --sumocfg)"
            )
        p = cands[0]
    return p


class ConnectedSpec:
    """How connected vehicles are chosen: ``ids:a,b`` | ``type:T`` | ``count:N`` | ``none``."""

    def __init__(self, kind: str, ids: tuple[str, ...] = (), vtype: str = "", count: int = 0) -> None:
        self.kind, self.ids, self.vtype, self.count = kind, ids, vtype, count

    def __repr__(self) -> str:
        if self.kind == "ids":
            return f"ids:{','.join(self.ids)}"
        if self.kind == "type":
            return f"type:{self.vtype}"
        if self.kind == "count":
            return f"count:{self.count}"
        return "none"


def parse_connected(spec) -> ConnectedSpec:
    if isinstance(spec, ConnectedSpec):
        return spec
    if spec is None or spec == "" or spec == "none":
        return ConnectedSpec("none")
    if isinstance(spec, (list, tuple)):
        return ConnectedSpec("ids", tuple(str(s) for s in spec))
    if isinstance(spec, int):
        return ConnectedSpec("count", count=int(spec))
    s = str(spec)
    kind, _, val = s.partition(":")
    if kind == "ids" and val:
        return ConnectedSpec("ids", tuple(x for x in val.split(",") if x))
    if kind == "type" and val:
        return ConnectedSpec("type", vtype=val)
    if kind == "count" and val.isdigit():
        return ConnectedSpec("count", count=int(val))
    raise ValueError(f"bad connected spec {s!r}: use ids:a,b | type:NAME | count:N | none")


class SumoWorld:
    """libsumo co-simulation: steps SUMO and exposes the world as arrays."""

    EXTERNAL_TYPE = "cp_external"
    #: CPU seconds spent inside SUMO's own step, summed over every world of this process
    #: (benchmarks split a run's cost into SUMO's and ours)
    sumo_cpu_s: float = 0.0

    def __init__(
        self,
        sumocfg: str | os.PathLike,
        seed: int = 42,
        connected="type:connected",
        step_length: float = 0.1,
        occluder_types: tuple[str, ...] | None = None,
        occluder_map=None,
        occluder_box: tuple[float, float, float, float] | None = None,
        extra_args: list[str] | None = None,
        count_region=None,
        count_reuse_ids: bool = False,
        read_box: tuple[float, float, float, float] | None = None,
    ) -> None:
        """``connected="count:N"`` keeps N connected vehicles inside ``count_region`` (anything
        with ``contains(x, y)``; None: the whole network): a connected vehicle that leaves the
        region (or arrives) stops being connected and a vehicle inside takes its place, with a
        new station id (``count_reuse_ids``: the station id it frees, so N long-lived agent
        processes with ids 1..N keep serving, as cp-sim does); a vehicle is connected at most once.
        ``read_box`` (x0, y0, x1, y1, containing the count region): the table holds only the vehicles
        whose centre lies in it, as ``region.crop_rows`` cuts it (all are still simulated and tracked)."""
        global _ACTIVE
        import libsumo
        from libsumo import constants as tc

        self.traci = libsumo
        self.tc = tc
        self.sumocfg = Path(sumocfg).resolve()
        if not self.sumocfg.is_file():
            raise FileNotFoundError(f"sumocfg not found: {self.sumocfg}")
        self.seed = int(seed)
        self.step_length = float(step_length)
        self.step_ns = int(round(self.step_length * 1e9))
        self.connected_spec = parse_connected(connected)
        self._rng = np.random.default_rng([self.seed & 0xFFFFFFFF, 0xC0])
        if _ACTIVE is not None:
            _ACTIVE.close()
        cmd = [
            "sumo",
            "-c",
            str(self.sumocfg),
            "--seed",
            str(self.seed),
            "--step-length",
            f"{self.step_length:g}",
            "--no-warnings",
            "true",
            "--no-step-log",
            "true",
            "--duration-log.disable",
            "true",
        ]
        cmd += list(extra_args or [])
        libsumo.start(cmd)
        _ACTIVE = self
        self._open = True
        self.step_count = 0
        self._vars = (tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED)
        self._static: dict[str, tuple[float, float, str]] = {}  # id -> length, width, vtype
        self._uid: dict[str, int] = {}
        self._next_uid = 1
        self._station: dict[str, int] = {}  # connected vehicle -> station id
        self._next_station = 1
        self._prev_yaw: dict[str, float] = {}
        self._external: set[str] = set()
        self._retired: set[str] = set()  # count:N vehicles that were connected once
        self._unsubscribed: set[str] = set()  # departed, subscribed at the next read
        self._count_region = count_region
        self._read_box = _checked_read_box(read_box, count_region)
        self._box_reader = BoxReader(libsumo, read_box, self._vars) if read_box is not None else None
        self._count_reuse = bool(count_reuse_ids)
        self.arrived: list[str] = []
        if self.connected_spec.kind == "ids":
            for k, vid in enumerate(self.connected_spec.ids):
                self._station[vid] = k + 1
            self._next_station = len(self.connected_spec.ids) + 1
        self.occluders = self._read_occluders(occluder_types, occluder_map, occluder_box)
        self.vehicles = np.zeros(0, dtype=VEHICLE_DTYPE)
        self._subscribe_new(libsumo.vehicle.getIDList())

    # -- static world ------------------------------------------------------------------
    def _read_occluders(self, types, type_map, box) -> Occluders:
        """The scenario's polygons sorted by the occluder type map (``occluder_types``);
        ``types`` (a tuple): exactly these types occlude."""
        from .occluder_types import OccluderTypeMap, PolygonShape
        from .occluders import occluders_of

        if types is not None:
            type_map = OccluderTypeMap.only_types(types)
        p = self.traci.polygon
        polys = [
            PolygonShape(
                pid, p.getType(pid), np.asarray(p.getShape(pid), dtype=float).reshape(-1, 2), bool(p.getFilled(pid))
            )
            for pid in p.getIDList()
        ]
        return occluders_of(polys, type_map, box)

    # -- time --------------------------------------------------------------------------
    @property
    def time_ns(self) -> int:
        return self.step_count * self.step_ns

    @property
    def time_s(self) -> float:
        return self.step_count * self.step_length

    # -- stepping ----------------------------------------------------------------------
    def _uid_for(self, vid: str) -> int:
        u = self._uid.get(vid)
        if u is None:
            used = set(self._uid.values())
            u = self._next_uid
            while u in used:
                u = u % TRUE_ID_MAX + 1
            self._next_uid = u % TRUE_ID_MAX + 1
            self._uid[vid] = u
        return u

    def _subscribe_new(self, ids, now: bool = True) -> None:
        """Departed vehicles: their static data, uid and (``now``, else at the next read)
        their subscription."""
        v = self.traci.vehicle
        new = [vid for vid in ids if vid not in self._static]
        for vid in new:
            self._static[vid] = (v.getLength(vid), v.getWidth(vid), v.getTypeID(vid))
            self._uid_for(vid)
        self._unsubscribed.update(new)
        if now:
            self._subscribe_pending()
        self._choose_connected(new)

    def _subscribe_pending(self) -> None:
        """Subscribe the vehicles departed since the last read that are still running (results
        come at once and in id order, so when a subscription is made changes nothing)."""
        if self._box_reader is None:  # else the box reader finds them
            for vid in self._unsubscribed:
                if vid in self._static:
                    self.traci.vehicle.subscribe(vid, self._vars)
        self._unsubscribed.clear()

    def _choose_connected(self, new) -> None:
        spec = self.connected_spec
        if spec.kind == "type":
            for vid in new:
                if self._static[vid][2] == spec.vtype and vid not in self._station:
                    self._station[vid] = self._next_station
                    self._next_station += 1

    def _new_count_station(self) -> int:
        if self._count_reuse:
            used = set(self._station.values())
            return next(i for i in range(1, self.connected_spec.count + len(used) + 2) if i not in used)
        self._next_station += 1
        return self._next_station - 1

    def _keep_count(self) -> None:
        """The count:N rule on the current table (see ``__init__``)."""
        v = self.vehicles
        if self.connected_spec.kind != "count":
            return
        if self._read_box is not None:  # running, connected, not read: outside the box, so the region
            rows = set(v["id"].tolist())
            for vid in [i for i in self._station if i in self._static and i not in rows and i not in self._external]:
                self._station.pop(vid)
                self._retired.add(vid)
        if len(v) == 0:
            return
        region = self._count_region
        inside = region.contains(v["x"], v["y"]) if region is not None else np.ones(len(v), dtype=bool)
        conn = v["connected"] & ~v["external"]
        for vid in v["id"][conn & ~inside]:
            self._station.pop(str(vid), None)
            self._retired.add(str(vid))
        need = self.connected_spec.count - int(np.count_nonzero(conn & inside))
        if need > 0:
            cand = [str(i) for i in v["id"][~v["connected"] & inside & ~v["external"]] if str(i) not in self._retired]
            for k in sorted(self._rng.permutation(len(cand))[:need]):
                self._station[cand[k]] = self._new_count_station()
        v["station_id"] = [self._station.get(str(i), 0) for i in v["id"]]
        v["connected"] = v["station_id"] > 0

    def step(self, n: int = 1) -> np.ndarray:
        """Advance n steps; returns (and keeps in ``self.vehicles``) the vehicle table."""
        sim = self.traci.simulation
        for _ in range(n):
            t = time.process_time()
            sim.step()
            SumoWorld.sumo_cpu_s += time.process_time() - t
            self.step_count += 1
            # subscriptions cost SUMO work every step: made once before the read, not per step
            self._subscribe_new(sim.getDepartedIDList(), now=False)
            arrived = sim.getArrivedIDList()
            self.arrived = list(arrived)
            if self._box_reader is not None:
                self._box_reader.track()
            for vid in arrived:
                if self._box_reader is not None:
                    self._box_reader.forget(vid)
                if self.connected_spec.kind == "count" and self._station.pop(vid, None) is not None:
                    self._retired.add(vid)
                self._static.pop(vid, None)
                self._uid.pop(vid, None)
                self._prev_yaw.pop(vid, None)
                self._external.discard(vid)
        self._subscribe_pending()
        self.vehicles = self._read()
        self._keep_count()
        return self.vehicles

    def _read(self) -> np.ndarray:
        tc = self.tc
        res = self._box_reader.results() if self._box_reader else self.traci.vehicle.getAllSubscriptionResults()
        ids = [vid for vid in res if vid in self._static]
        n = len(ids)
        a = np.zeros(n, dtype=VEHICLE_DTYPE)
        if n == 0:
            return a
        pos = np.array([res[i][tc.VAR_POSITION] for i in ids], dtype=float).reshape(n, 2)
        ang = np.array([res[i][tc.VAR_ANGLE] for i in ids], dtype=float)
        st = [self._static[i] for i in ids]
        length = np.array([s[0] for s in st], dtype=float)
        yaw = sumo_angle_to_yaw(ang)
        cx, cy = front_to_centre(pos[:, 0], pos[:, 1], yaw, length)
        prev = np.array([self._prev_yaw.get(i, np.nan) for i in ids])
        if self._box_reader is not None:  # the vehicles read: any in the box next step is among them
            self._prev_yaw = dict(zip(ids, yaw.tolist()))
        else:  # every vehicle's: a yaw rate needs the last step's heading
            self._prev_yaw.update(zip(ids, yaw.tolist()))
        if self._read_box is not None:  # the rest only for the rows kept
            x0, y0, x1, y1 = self._read_box
            keep = np.flatnonzero((cx >= x0) & (cx <= x1) & (cy >= y0) & (cy <= y1))
            ids, st = [ids[j] for j in keep], [st[j] for j in keep]
            yaw, prev, length, cx, cy = yaw[keep], prev[keep], length[keep], cx[keep], cy[keep]
            a = np.zeros(len(ids), dtype=VEHICLE_DTYPE)
        spd = np.array([res[i][tc.VAR_SPEED] for i in ids], dtype=float)
        width = np.array([s[1] for s in st], dtype=float)
        yr = wrap_angle(yaw - prev) / self.step_length
        yr = np.where(np.isfinite(yr), yr, 0.0)
        a["id"] = ids
        a["uid"] = [self._uid[i] for i in ids]
        a["station_id"] = [self._station.get(i, 0) for i in ids]
        a["connected"] = a["station_id"] > 0
        a["external"] = [i in self._external for i in ids]
        a["x"], a["y"], a["yaw"] = cx, cy, yaw
        a["speed"] = spd
        a["vx"], a["vy"] = spd * np.cos(yaw), spd * np.sin(yaw)
        a["yaw_rate"] = yr
        a["length"], a["width"] = length, width
        a["vtype"] = [s[2] for s in st]
        return a

    # -- connected vehicles ------------------------------------------------------------
    @property
    def stations(self) -> dict[str, int]:
        """Connected vehicle id -> station id (including ones not yet departed)."""
        return dict(self._station)

    def connected_indices(self) -> np.ndarray:
        return np.flatnonzero(self.vehicles["connected"])

    def add_connected(self, vid: str) -> int:
        """Make vehicle ``vid`` connected (now or when it departs); returns its station id."""
        if vid not in self._station:
            self._station[vid] = self._next_station
            self._next_station += 1
        return self._station[vid]

    def insert_vehicle(
        self,
        vid: str,
        route_edges,
        vtype: str | None = None,
        connected: bool = True,
        depart: str = "now",
        repeat: int = 0,
        depart_pos: str = "base",
    ) -> None:
        """Insert an extra vehicle on a route given as edge ids (benchmarks, scripted runs)."""
        v, r = self.traci.vehicle, self.traci.route
        rid = f"cp_route_{vid}"
        edges = list(route_edges) * (1 + int(repeat))
        r.add(rid, edges)
        types = self.traci.vehicletype.getIDList()
        t = vtype if vtype is not None else ("connected" if "connected" in types else "DEFAULT_VEHTYPE")
        v.add(vid, rid, typeID=t, depart=depart, departLane="best", departSpeed="max", departPos=depart_pos)
        if connected:
            self.add_connected(vid)

    # -- hybrid mode: externally driven vehicles ---------------------------------------
    def add_external(
        self,
        vid: str,
        x: float,
        y: float,
        yaw: float,
        length: float = 4.5,
        width: float = 1.8,
        speed: float = 0.0,
        connected: bool = True,
    ) -> None:
        """Add a vehicle whose pose comes from outside (a real vehicle's mirror). It is placed
        at the centre pose (x, y, yaw) at once and then moved with ``move_external``."""
        tr = self.traci
        types = tr.vehicletype.getIDList()
        if self.EXTERNAL_TYPE not in types:
            tr.vehicletype.copy("DEFAULT_VEHTYPE", self.EXTERNAL_TYPE)
        edge = next(e for e in tr.edge.getIDList() if not e.startswith(":"))
        rid = f"cp_ext_{vid}"
        tr.route.add(rid, [edge])
        tr.vehicle.add(vid, rid, typeID=self.EXTERNAL_TYPE, depart="now")
        tr.vehicle.setLength(vid, float(length))
        tr.vehicle.setWidth(vid, float(width))
        tr.vehicle.setSpeedMode(vid, 0)
        self._external.add(vid)
        if connected:
            self.add_connected(vid)
        self.move_external(vid, x, y, yaw, speed)
        self._static[vid] = (float(length), float(width), self.EXTERNAL_TYPE)
        tr.vehicle.subscribe(vid, self._vars)
        self._uid_for(vid)

    def move_external(self, vid: str, x: float, y: float, yaw: float, speed: float | None = None) -> None:
        """Move an external vehicle to centre pose (x, y, yaw) (takes effect at the next step)."""
        tr = self.traci
        length = self._static.get(vid, (tr.vehicle.getLength(vid),))[0]
        fx, fy = centre_to_front(x, y, yaw, length)
        tr.vehicle.moveToXY(vid, "", -1, fx, fy, angle=yaw_to_sumo_angle(yaw), keepRoute=2)
        if speed is not None:
            tr.vehicle.setSpeed(vid, max(float(speed), 0.0))

    def set_station(self, vid: str, station_id: int) -> None:
        """Give vehicle ``vid`` a fixed station id (e.g. a real vehicle's own id in hybrid mode)."""
        self._station[vid] = int(station_id)

    def remove_vehicle(self, vid: str) -> None:
        """Remove a vehicle now, with its subscription and bookkeeping (a removed vehicle is
        not reported as arrived, so the tables are cleaned here)."""
        try:
            self.traci.vehicle.unsubscribe(vid)
        except Exception:
            pass
        try:
            self.traci.vehicle.remove(vid)
        except Exception:
            pass
        for table in (self._static, self._uid, self._prev_yaw, self._station):
            table.pop(vid, None)
        self._external.discard(vid)

    # -- lifecycle ---------------------------------------------------------------------
    def min_expected(self) -> int:
        return int(self.traci.simulation.getMinExpectedNumber())

    def close(self) -> None:
        global _ACTIVE
        if self._open:
            try:
                self.traci.close()
            except Exception as e:
                print(f"sumo close: {e}", file=sys.stderr)
            self._open = False
            if _ACTIVE is self:
                _ACTIVE = None

    def __enter__(self) -> SumoWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _checked_read_box(read_box, count_region):
    """``read_box``, or ValueError when it does not contain the count region's box."""
    if read_box is not None and count_region is not None and hasattr(count_region, "bbox"):
        rx0, ry0, rx1, ry1 = count_region.bbox()
        if rx0 < read_box[0] or ry0 < read_box[1] or rx1 > read_box[2] or ry1 > read_box[3]:
            raise ValueError("read_box must contain the count region")
    return read_box
