"""Pure converters from wire models to Foxglove well-known JSON messages.

Every function here takes a model (or plain numbers) and returns a plain ``dict`` that
validates against Foxglove's JSON Schema of the same name, derived from the schema that
foxglove-sdk ships (``foxglove_jsonschema``). No I/O.

Frames: everything lives in ``map`` (ENU metres, the contract's one local frame). Each
agent also gets a frame ``agent/<station_id>`` (its ego pose) through
``foxglove.FrameTransform``, so a user can follow one vehicle in the 3D panel.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from functools import cache
from typing import Any

MAP_FRAME = "map"

GRID = "foxglove.Grid"
SCENE_UPDATE = "foxglove.SceneUpdate"
FRAME_TRANSFORM = "foxglove.FrameTransform"
FRAME_TRANSFORMS = "foxglove.FrameTransforms"


@cache
def schema_bytes(name: str) -> bytes:
    """The JSON Schema for a Foxglove well-known type, as stored in MCAP."""
    from .foxglove_jsonschema import json_schema_bytes

    return json_schema_bytes(name)


@cache
def schema(name: str) -> dict:
    return json.loads(schema_bytes(name))


def time_dict(ns: int) -> dict:
    ns = max(0, int(ns))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def yaw_quaternion(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def _pose(x: float, y: float, z: float, yaw: float) -> dict:
    return {"position": {"x": float(x), "y": float(y), "z": float(z)}, "orientation": yaw_quaternion(float(yaw))}


def _color(r: float, g: float, b: float, a: float) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


# Colours: agents blue, their perceived objects orange (alpha = existence confidence),
# ground truth translucent grey (connected vehicles green).
AGENT_COLOR = (0.15, 0.45, 1.0, 0.9)
OBJECT_COLOR = (1.0, 0.55, 0.0)
TRUTH_COLOR = (0.6, 0.6, 0.6, 0.35)
TRUTH_CONNECTED_COLOR = (0.2, 0.85, 0.3, 0.35)


def cube(x: float, y: float, yaw: float, length: float, width: float, height: float, color) -> dict:
    return {
        "pose": _pose(x, y, height / 2.0, yaw),
        "size": {"x": float(max(length, 0.05)), "y": float(max(width, 0.05)), "z": float(height)},
        "color": _color(*color),
    }


def entity(
    entity_id: str,
    stamp_ns: int,
    *,
    cubes: Iterable[dict] = (),
    texts: Iterable[dict] = (),
    metadata: dict[str, object] | None = None,
    frame_id: str = MAP_FRAME,
    lifetime_ns: int = 0,
) -> dict:
    """A ``foxglove.SceneEntity`` with every array present (the schema requires them)."""
    return {
        "timestamp": time_dict(stamp_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": time_dict(lifetime_ns),
        "frame_locked": False,
        "metadata": [{"key": str(k), "value": str(v)} for k, v in (metadata or {}).items()],
        "arrows": [],
        "cubes": list(cubes),
        "spheres": [],
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": list(texts),
        "models": [],
    }


def text(x: float, y: float, z: float, label: str, size: float = 1.0) -> dict:
    return {
        "pose": _pose(x, y, z, 0.0),
        "billboard": True,
        "font_size": float(size),
        "scale_invariant": False,
        "color": _color(1.0, 1.0, 1.0, 1.0),
        "text": label,
    }


def scene_update(entities: list[dict], deletions: list[dict] | None = None) -> dict:
    return {"deletions": deletions or [], "entities": entities}


# --- model -> foxglove ----------------------------------------------------------------


def cpm_to_scene_update(cpm: Any, lifetime_ns: int = 1_000_000_000) -> dict:
    """One CPM -> a SceneUpdate with the agent (entity ``agent/<id>``) and its perceived
    objects (entity ``agent/<id>/objects``). Entities replace the previous ones of the same
    id, and expire after ``lifetime_ns`` when the agent falls silent."""
    h = cpm.header
    ov = cpm.originating_vehicle
    sid = h.station_id
    stamp = h.generation_time_ns
    agent = entity(
        f"agent/{sid}",
        stamp,
        cubes=[cube(ov.x, ov.y, ov.yaw, ov.length, ov.width, 1.6, AGENT_COLOR)],
        texts=[text(ov.x, ov.y, 2.5, str(sid))],
        metadata={"station_id": sid, "seq": h.seq, "x_std": ov.x_std, "y_std": ov.y_std},
        lifetime_ns=lifetime_ns,
    )
    objects = entity(
        f"agent/{sid}/objects",
        stamp,
        cubes=[
            cube(o.x, o.y, o.yaw, o.length, o.width, 1.4, (*OBJECT_COLOR, 0.25 + 0.5 * float(o.existence_confidence)))
            for o in cpm.objects
        ],
        metadata={"station_id": sid, "objects": len(cpm.objects)},
        lifetime_ns=lifetime_ns,
    )
    return scene_update([agent, objects])


def truth_to_scene_update(truth: Any) -> dict:
    """GroundTruth -> one entity ``truth`` holding every vehicle as a cube."""
    cubes = [
        cube(v.x, v.y, v.yaw, v.length, v.width, 1.5, TRUTH_CONNECTED_COLOR if v.connected else TRUTH_COLOR)
        for v in truth.vehicles
    ]
    return scene_update(
        [entity("truth", truth.time_ns, cubes=cubes, metadata={"step": truth.step, "vehicles": len(cubes)})]
    )


def frame_transform(stamp_ns: int, parent: str, child: str, x: float, y: float, yaw: float, z: float = 0.0) -> dict:
    return {
        "timestamp": time_dict(stamp_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": float(x), "y": float(y), "z": float(z)},
        "rotation": yaw_quaternion(float(yaw)),
    }


def cpm_frame_transform(cpm: Any) -> dict:
    """map -> agent/<station_id> at the agent's reported ego pose."""
    ov = cpm.originating_vehicle
    return frame_transform(
        cpm.header.generation_time_ns, MAP_FRAME, f"agent/{cpm.header.station_id}", ov.x, ov.y, ov.yaw
    )
