"""Key expressions: the one module that builds and parses them.

Layout (``<s>`` is the scenario, the key space of one run)::

    cp/<s>/cpm/<station_id>            CPM from one agent
    cp/<s>/cpm/<station_id>/z<ix>_<iy>   the same, routed by the agent's zone (region sharding):
                                       the square of ``zone_m`` metres holding its position,
                                       ix = floor(x / zone_m), iy = floor(y / zone_m)
    cp/<s>/real/<station_id>           a real vehicle's own CPMs, before its adapter checks them
    cp/<s>/view/<station_id>           simulator -> agent virtual view
    cp/<s>/truth                       ground truth frame
    cp/<s>/truthgrid                   ground-truth occupancy grid
    cp/<s>/clock                       simulation clock
    cp/<s>/map                         the map frame's WGS84 origin (retained: queryable + periodic)
    cp/<s>/grid/<region>               fused occupancy grid
    cp/<s>/uncertainty/<region>        uncertainty map
    cp/<s>/reliability/<region>        reliability report
    cp/<s>/alive/<role>/<id>           liveliness token of one process
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from . import mapframe, models
from .errors import RejectedInput

ROOT = "cp"
_CHUNK = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_ZONE = re.compile(r"^z(-?\d{1,9})_(-?\d{1,9})$")

KIND_MODEL: dict[str, type[models.Strict]] = {
    "cpm": models.CPM,
    "real": models.CPM,
    "view": models.AgentView,
    "truth": models.GroundTruth,
    "truthgrid": models.TruthGrid,
    "clock": models.Clock,
    "map": mapframe.MapFrame,
    "grid": models.FusedGrid,
    "uncertainty": models.UncertaintyMap,
    "reliability": models.ReliabilityReport,
}
_KINDS_WITH_ID = {"cpm", "real", "view", "grid", "uncertainty", "reliability"}
_STATION_KINDS = {"cpm", "real", "view"}


class KeyError_(RejectedInput, ValueError):
    """A key that does not follow the layout above."""


def _chunk(value: object, what: str) -> str:
    s = str(value)
    if not _CHUNK.match(s):
        raise KeyError_(f"invalid {what} {s!r}: use 1-64 of [A-Za-z0-9_.-]")
    return s


def cpm(scenario: str, station_id: int, zone: tuple[int, int] | None = None) -> str:
    base = f"{ROOT}/{_chunk(scenario, 'scenario')}/cpm/{int(station_id)}"
    return base if zone is None else f"{base}/{zone_chunk(zone)}"


def zone_of(x: float, y: float, zone_m: float) -> tuple[int, int]:
    """The zone (square of ``zone_m`` metres on the map frame's lattice) that holds (x, y)."""
    return (math.floor(x / zone_m), math.floor(y / zone_m))


def zone_chunk(zone: tuple[int, int]) -> str:
    return f"z{int(zone[0])}_{int(zone[1])}"


def cpm_plain_all(scenario: str) -> str:
    """Every agent's CPMs on plain (not zone-routed) keys."""
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/cpm/*"


def cpms_in_zone(scenario: str, zone: tuple[int, int]) -> str:
    """Every agent's CPMs routed through one zone: what a region's server subscribes to."""
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/cpm/*/{zone_chunk(zone)}"


def real(scenario: str, station_id: int) -> str:
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/real/{int(station_id)}"


def view(scenario: str, station_id: int) -> str:
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/view/{int(station_id)}"


def truth(scenario: str) -> str:
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/truth"


def truth_grid(scenario: str) -> str:
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/truthgrid"


def clock(scenario: str) -> str:
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/clock"


def map_frame(scenario: str) -> str:
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/map"


def grid(scenario: str, region: str = "main") -> str:
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/grid/{_chunk(region, 'region')}"


def uncertainty(scenario: str, region: str = "main") -> str:
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/uncertainty/{_chunk(region, 'region')}"


def reliability(scenario: str, region: str = "main") -> str:
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/reliability/{_chunk(region, 'region')}"


def alive(scenario: str, role: str, ident: object) -> str:
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/alive/{_chunk(role, 'role')}/{_chunk(ident, 'id')}"


def all_of(scenario: str, kind: str) -> str:
    """Wildcard over one kind, e.g. ``all_of('roundabout', 'grid') == 'cp/roundabout/grid/*'``;
    for CPMs ``cp/<s>/cpm/**``: plain and zone-routed keys alike."""
    base = f"{ROOT}/{_chunk(scenario, 'scenario')}/{kind}"
    if kind == "cpm":
        return f"{base}/**"
    return f"{base}/*" if kind in _KINDS_WITH_ID else base


def alive_all(scenario: str, role: str = "*") -> str:
    return f"{ROOT}/{_chunk(scenario, 'scenario')}/alive/{role}/*"


@dataclass(frozen=True)
class ParsedKey:
    scenario: str
    kind: str
    ident: str | None = None
    role: str | None = None
    zone: tuple[int, int] | None = None

    @property
    def model(self) -> type[models.Strict] | None:
        return KIND_MODEL.get(self.kind)

    @property
    def station_id(self) -> int | None:
        if self.kind in _STATION_KINDS and self.ident is not None:
            return int(self.ident)
        return None


def parse(key: str) -> ParsedKey:
    """Parse a concrete key; raises ``KeyError_`` if it is not one of ours."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise KeyError_(f"not a cp key: {key!r}")
    scenario, kind, rest = parts[1], parts[2], parts[3:]
    if kind == "alive" and len(rest) == 2:
        return ParsedKey(scenario, kind, ident=rest[1], role=rest[0])
    if kind == "cpm" and len(rest) == 2 and rest[0].isdigit():
        m = _ZONE.match(rest[1])
        if m is None:
            raise KeyError_(f"zone in {key!r} is not z<ix>_<iy>")
        return ParsedKey(scenario, kind, ident=rest[0], zone=(int(m.group(1)), int(m.group(2))))
    if kind in _KINDS_WITH_ID and len(rest) == 1:
        if kind in _STATION_KINDS and not rest[0].isdigit():
            raise KeyError_(f"station id in {key!r} is not an integer")
        return ParsedKey(scenario, kind, ident=rest[0])
    if kind in KIND_MODEL and kind not in _KINDS_WITH_ID and not rest:
        return ParsedKey(scenario, kind)
    raise KeyError_(f"unknown key layout: {key!r}")


def model_for_key(key: str) -> type[models.Strict]:
    p = parse(key)
    if p.model is None:
        raise KeyError_(f"key {key!r} carries no message model")
    return p.model
