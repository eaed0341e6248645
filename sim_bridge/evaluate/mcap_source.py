"""``cp-eval --mcap LOG``: ground truth frames and CPMs from a recorded log.

Uses ``sim_bridge.mcap_io.reader.iter_messages`` (tolerant streaming: a log a crashed recorder
left behind is read up to its last good record) and ``cp_schemas.codec.decode_for_key``.

* every ``cp/<s>/truth`` message is one frame: its vehicles become the frame's vehicle table
  (connected ones carry their station id), its occluders the static map;
* at each frame, each station's input is its latest ``cp/<s>/cpm/<id>`` message generated at or
  before the frame time and at most ``max_age_s`` old (what the live server would hold), so
  the log's own delays, drops and localization noise are what gets evaluated;
* the noise level is the log's: its key in results.json is the median reported position std.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cp_fusion_server.adapters import agent_input
from cp_fusion_server.core import AgentInput
from cp_schemas import codec, keys, models
from cp_schemas.errors import NothingToScore
from sim_bridge.mcap_io.reader import StreamResult, iter_messages
from sim_bridge.world.sensors import Occluders
from sim_bridge.world.state import VEHICLE_DTYPE

__all__ = ["read_log"]


def _table(gt: models.GroundTruth, uids: dict[str, int]) -> np.ndarray:
    a = np.zeros(len(gt.vehicles), dtype=VEHICLE_DTYPE)
    for i, v in enumerate(gt.vehicles):
        uid = uids.setdefault(v.vehicle_id, len(uids) + 1)
        sid = int(v.station_id) if (v.connected and v.station_id is not None) else 0
        a[i] = (
            v.vehicle_id[:64],
            uid,
            sid,
            v.x,
            v.y,
            v.yaw,
            v.vx,
            v.vy,
            math.hypot(v.vx, v.vy),
            0.0,
            v.length,
            v.width,
            sid > 0,
            v.real,
            "",
        )
    return a


def read_log(path: str | Path, max_age_s: float = 1.0):
    """(tables, views, occluders, step_s, noise, info) from a log; see the module docstring."""
    truths: list[models.GroundTruth] = []
    cpms: dict[int, list[tuple[int, AgentInput]]] = {}
    res = StreamResult()
    last_sensors: dict[int, list[models.SensorInfo]] = {}
    views_seen: dict[int, list[tuple[int, AgentInput]]] = {}
    for lm in iter_messages(path, res):
        if lm.kind != "raw":
            continue
        try:
            p = keys.parse(lm.topic)
        except Exception:
            continue
        kind = getattr(p, "kind", None)
        if kind == "view":  # a log of cp-sim alone: the simulator's views stand in for CPMs
            kind = "cpm_view"
        if kind not in ("truth", "cpm", "cpm_view"):
            continue
        try:
            msg = codec.decode_for_key(lm.topic, lm.message.data)
        except Exception:
            continue
        if isinstance(msg, models.GroundTruth):
            truths.append(msg)
        elif isinstance(msg, models.AgentView):
            views_seen.setdefault(int(msg.station_id), []).append((int(msg.time_ns), agent_input(msg)))
        elif isinstance(msg, models.CPM):
            sid = int(msg.header.station_id)
            if msg.sensors:  # sent at least every 1 s, not in every CPM
                last_sensors[sid] = msg.sensors
            ai = agent_input(msg, last_sensors.get(sid))
            cpms.setdefault(ai.station_id, []).append((ai.t_ns, ai))
    if not truths:
        raise NothingToScore(f"{path}: no ground truth frames (cp/<scenario>/truth) in the log")
    if not cpms and views_seen:
        cpms = views_seen
    if not cpms:
        raise NothingToScore(f"{path}: no CPMs (cp/<scenario>/cpm/<id>) in the log")
    truths.sort(key=lambda g: g.time_ns)
    for lst in cpms.values():
        lst.sort(key=lambda x: x[0])
    times = np.array([g.time_ns for g in truths], dtype=np.int64)
    step_s = float(np.median(np.diff(times))) * 1e-9 if len(times) > 1 else 0.1
    uids: dict[str, int] = {}
    tables = [_table(g, uids) for g in truths]
    views: list[dict] = []
    stamps = {s: np.array([t for t, _ in lst], dtype=np.int64) for s, lst in cpms.items()}
    max_age = int(max_age_s * 1e9)
    for t in times:
        fr = {}
        for s, lst in cpms.items():
            j = int(np.searchsorted(stamps[s], t, side="right")) - 1
            if j >= 0 and t - stamps[s][j] <= max_age:
                fr[s] = lst[j][1]
        views.append(fr)
    occl = truths[0].occluders
    occluders = Occluders([np.array(o.xy(), dtype=float) for o in occl], [o.occluder_id for o in occl])
    stds = [a.pos_std for lst in cpms.values() for _, a in lst]
    noise = float(np.median(stds)) if stds else 0.0
    info = {
        "log": str(path),
        "complete": res.complete,
        "error": res.error,
        "truth_frames": len(truths),
        "cpms": sum(len(v) for v in cpms.values()),
        "stations": sorted(cpms),
        "truth_steps": [int(g.step) for g in truths],  # the simulator step of each table, in order
    }
    return tables, views, occluders, step_s, noise, info
