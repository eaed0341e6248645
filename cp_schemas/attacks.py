"""Misbehaviour: a seeded library of attacks a virtual agent can mount on its own views.

    cp-agent --station-id 3 --source sim --attack ghost:8 --attack-seed 7

Each attack turns the view an honest agent would send into what a faulty or malicious one sends,
in the style of the VeReMi extension's misbehaviour types, so detection and mitigation can be
measured on the live process chain:

| name | ARG (default) | what the agent sends |
|---|---|---|
| ``constant`` | ``X,Y`` (0,0) | its ego position pinned at X,Y |
| ``offset`` | ``DX,DY`` (4,0) | its ego position shifted by DX,DY metres |
| ``random`` | ``R`` (20) | its ego position drawn uniformly within R m of the truth, every view |
| ``ghost`` | ``D`` (10) | an extra vehicle D m ahead of itself that is not there |
| ``erase`` | ``F`` (1.0) | a fraction F of the objects it sees left out (they are fused as free) |
| ``replay`` | ``S`` (2.0) | the view of S seconds ago, stamped now |
| ``future`` | ``S`` (3600) | its stamps S seconds ahead |
| ``skew`` | ``MS`` (300) | its stamps MS milliseconds off (a drifting clock) |
| ``sybil`` | ``N`` (5) | N invented stations around itself, each claiming an empty 360-degree view |

Random draws come from ``--attack-seed`` (default: the station id), so a run is reproducible.
``sybil`` views carry station ids ``1_000_000 * id + k``; cp-agent publishes each on its own key
with its own liveliness token, as an attacker on an open bus would.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from cp_schemas import models

DEFAULTS: dict[str, tuple[float, ...]] = {
    "constant": (0.0, 0.0),
    "offset": (4.0, 0.0),
    "random": (20.0,),
    "ghost": (10.0,),
    "erase": (1.0,),
    "replay": (2.0,),
    "future": (3600.0,),
    "skew": (300.0,),
    "sybil": (5.0,),
}
SYBIL_BASE = 1_000_000


@dataclass
class Attack:
    """One attack with its parameters; ``apply`` maps an honest view to the views sent."""

    name: str
    params: tuple[float, ...]
    rng: np.random.Generator
    _past: deque[models.AgentView] = field(default_factory=lambda: deque(maxlen=10_000))

    def apply(self, view: models.AgentView) -> list[models.AgentView]:
        out: list[models.AgentView] = getattr(self, f"_{self.name}")(view)
        return out

    def _ego(self, view: models.AgentView, x: float, y: float) -> list[models.AgentView]:
        x = float(np.clip(x, -models.COORD, models.COORD))
        y = float(np.clip(y, -models.COORD, models.COORD))
        return [view.model_copy(update={"ego": view.ego.model_copy(update={"x": x, "y": y})})]

    def _constant(self, view: models.AgentView) -> list[models.AgentView]:
        return self._ego(view, self.params[0], self.params[1])

    def _offset(self, view: models.AgentView) -> list[models.AgentView]:
        return self._ego(view, view.ego.x + self.params[0], view.ego.y + self.params[1])

    def _random(self, view: models.AgentView) -> list[models.AgentView]:
        r = self.params[0] * math.sqrt(self.rng.random())
        a = self.rng.uniform(0, 2 * math.pi)
        return self._ego(view, view.ego.x + r * math.cos(a), view.ego.y + r * math.sin(a))

    def _ghost(self, view: models.AgentView) -> list[models.AgentView]:
        e, d = view.ego, self.params[0]
        gid = max((o.object_id for o in view.objects), default=0) + 1
        ghost = models.PerceivedObject(
            object_id=min(gid, 65535),
            x=e.x + d * math.cos(e.yaw),
            y=e.y + d * math.sin(e.yaw),
            yaw=e.yaw,
            vx=e.vx,
            vy=e.vy,
        )
        objs = (view.objects + [ghost])[: models.MAX_OBJECTS]
        return [view.model_copy(update={"objects": objs})]

    def _erase(self, view: models.AgentView) -> list[models.AgentView]:
        keep = self.rng.random(len(view.objects)) >= self.params[0]
        return [view.model_copy(update={"objects": [o for o, k in zip(view.objects, keep) if k]})]

    def _replay(self, view: models.AgentView) -> list[models.AgentView]:
        self._past.append(view)
        lag = int(self.params[0] * 1e9)
        old = next((v for v in self._past if v.time_ns >= view.time_ns - lag), view)
        return [old.model_copy(update={"time_ns": view.time_ns})]

    def _stamped(self, view: models.AgentView, shift_ns: int) -> list[models.AgentView]:
        return [view.model_copy(update={"time_ns": int(np.clip(view.time_ns + shift_ns, 0, 2**63 - 1))})]

    def _future(self, view: models.AgentView) -> list[models.AgentView]:
        return self._stamped(view, int(self.params[0] * 1e9))

    def _skew(self, view: models.AgentView) -> list[models.AgentView]:
        return self._stamped(view, int(self.params[0] * 1e6))

    def _sybil(self, view: models.AgentView) -> list[models.AgentView]:
        n = max(1, int(self.params[0]))
        out = [view]
        for k in range(n):
            a = 2 * math.pi * k / n
            ego = view.ego.model_copy(update={"x": view.ego.x + 4.0 * math.cos(a), "y": view.ego.y + 4.0 * math.sin(a)})
            out.append(
                view.model_copy(
                    update={
                        "station_id": sybil_id(view.station_id, k),
                        "ego": ego,
                        "objects": [],
                        "sensors": [models.SensorInfo(fov_deg=360.0, range_m=30.0)],
                    }
                )
            )
        return out


def sybil_id(station_id: int, k: int) -> int:
    return (SYBIL_BASE * station_id + k) % 2**32


def parse(spec: str, seed: int) -> Attack:
    """``NAME`` or ``NAME:A[,B]`` -> Attack. Raises ValueError with the choices."""
    name, _, arg = spec.strip().lower().partition(":")
    if name not in DEFAULTS:
        raise ValueError(f"--attack {spec!r}: unknown attack; choose from {', '.join(DEFAULTS)}")
    try:
        params = tuple(float(v) for v in arg.split(",")) if arg else DEFAULTS[name]
    except ValueError:
        raise ValueError(f"--attack {spec!r}: parameters must be numbers, e.g. offset:4,0") from None
    if len(params) != len(DEFAULTS[name]) or not all(math.isfinite(p) for p in params):
        raise ValueError(f"--attack {spec!r}: {name} takes {len(DEFAULTS[name])} finite number(s)")
    return Attack(name, params, np.random.default_rng(seed))
