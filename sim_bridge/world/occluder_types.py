"""Which polygons block line of sight: a type map from SUMO polygon ``type`` to a decision.

An OSM import (polyconvert) puts every mapped area into the scenario's polygon file: houses,
but also grass, forests, parking lots, tree rows, and outlines far larger than the map.
Only some of them hide a car from a sensor. A *type map* decides, per polygon type:

    # occluder map: one rule per line, the first rule whose pattern matches the type wins
    # PATTERN (fnmatch, case-insensitive)   ACTION (occlude|ignore)   CATEGORY (for the report)
    building*        occlude   buildings
    barrier.wall     occlude   walls
    landuse*         ignore    landuse

Shapes drawn unfilled (``fill="0"``: lines, outlines) never occlude, whatever their type: a
tree row or a boundary is not a solid area. Types no rule names are ignored and reported as
``unknown (type, ...)``, so a user sees at once that their map needs a rule. ``DEFAULT_RULES``
is the built-in map; ``--occluder-map FILE`` replaces it (``--occluder-map all`` makes every
filled polygon occlude, as older releases did).
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cp_schemas.errors import ConfigurationError

__all__ = [
    "Rule",
    "OccluderTypeMap",
    "PolygonShape",
    "Classification",
    "DEFAULT_RULES",
    "classify",
    "load_type_map",
    "clip_polygon_to_box",
]

DEFAULT_RULES = """\
# built-in occluder map (sim_bridge/world/occluder_types.py); see docs/evaluation.md
building*            occlude  buildings
house*               occlude  buildings
barrier.wall         occlude  walls
barrier.city_wall    occlude  walls
wall*                occlude  walls
man_made.tower       occlude  buildings
island               occlude  islands
landuse*             ignore   landuse
residential          ignore   landuse
commercial           ignore   landuse
industrial           ignore   landuse
farm                 ignore   landuse
military             ignore   landuse
harbour              ignore   landuse
natural*             ignore   natural
forest               ignore   natural
water*               ignore   water
land                 ignore   natural
bay                  ignore   water
strait               ignore   water
leisure*             ignore   leisure
park                 ignore   leisure
tourism*             ignore   leisure
sport*               ignore   leisure
amenity.parking*     ignore   parking
parking*             ignore   parking
amenity*             ignore   amenity
highway*             ignore   roads
railway*             ignore   rails
boundary*            ignore   boundaries
"""


@dataclass(frozen=True)
class Rule:
    pattern: str
    occlude: bool
    category: str


@dataclass(frozen=True)
class OccluderTypeMap:
    """An ordered list of rules; ``all_filled`` makes every filled polygon occlude."""

    rules: tuple[Rule, ...] = ()
    all_filled: bool = False
    source: str = "built-in"

    def decide(self, ptype: str) -> Rule | None:
        t = ptype.lower()
        for r in self.rules:
            if fnmatch.fnmatchcase(t, r.pattern):
                return r
        return None

    @classmethod
    def parse(cls, text: str, source: str = "text") -> OccluderTypeMap:
        rules = []
        for n, raw in enumerate(text.splitlines(), 1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            parts = line.split()
            if len(parts) not in (2, 3) or parts[1] not in ("occlude", "ignore"):
                raise ConfigurationError(
                    f"{source}:{n}: expected 'PATTERN occlude|ignore [CATEGORY]', got {raw.strip()!r}"
                )
            cat = parts[2] if len(parts) == 3 else parts[0].split(".")[0].rstrip("*") or "other"
            rules.append(Rule(parts[0].lower(), parts[1] == "occlude", cat))
        return cls(tuple(rules), source=source)

    @classmethod
    def only_types(cls, types) -> OccluderTypeMap:
        """Exactly these polygon types occlude (cp-sim's older ``--occluder-types``)."""
        return cls(tuple(Rule(str(t).lower(), True, str(t)) for t in types), source="--occluder-types")


def load_type_map(spec: str | Path | None) -> OccluderTypeMap:
    """``None`` or ``default``: the built-in map; ``all``: every filled polygon; else a file."""
    if spec is None or str(spec) == "default":
        return OccluderTypeMap.parse(DEFAULT_RULES, "built-in")
    if str(spec) == "all":
        return OccluderTypeMap(all_filled=True, source="all")
    path = Path(spec)
    if not path.is_file():
        raise ConfigurationError(f"occluder map not found: {path} (use default, all, or a rules file)")
    return OccluderTypeMap.parse(path.read_text(), str(path))


@dataclass(frozen=True)
class PolygonShape:
    """One ``<poly>`` as read from libsumo or sumolib."""

    id: str
    type: str
    shape: np.ndarray
    filled: bool = True


@dataclass
class Classification:
    """The occluding polygons and what was left out, by category."""

    occluding: list[PolygonShape] = field(default_factory=list)
    kept: dict[str, int] = field(default_factory=dict)
    ignored: dict[str, int] = field(default_factory=dict)
    unknown_types: dict[str, int] = field(default_factory=dict)
    clipped: int = 0
    outside: int = 0

    def summary(self) -> str:
        """``occluders: 412 buildings; ignored: 37 landuse, 9 natural, 3 lines``."""

        def fmt(d: dict[str, int]) -> str:
            return ", ".join(f"{n} {k}" for k, n in sorted(d.items(), key=lambda kv: (-kv[1], kv[0]))) or "none"

        ign = dict(self.ignored)
        if self.unknown_types:
            ign["unknown (" + ", ".join(sorted(self.unknown_types)) + ")"] = sum(self.unknown_types.values())
        s = f"occluders: {fmt(self.kept)}; ignored: {fmt(ign)}"
        if self.clipped or self.outside:
            s += f"; region: {self.clipped} clipped, {self.outside} outside"
        return s

    def to_dict(self) -> dict:
        return {
            "occluding": self.kept,
            "ignored": self.ignored,
            "unknown_types": self.unknown_types,
            "clipped": self.clipped,
            "outside_region": self.outside,
        }


def classify(
    polygons, type_map: OccluderTypeMap | None = None, box: tuple[float, float, float, float] | None = None
) -> Classification:
    """Sort polygons into occluders and ignored ones; with ``box`` (x0, y0, x1, y1), clip
    occluders to it and drop those entirely outside (a polygon larger than the region is
    never rasterised whole)."""
    tm = type_map or load_type_map(None)
    out = Classification()
    for p in polygons:
        shape = np.asarray(p.shape, dtype=float).reshape(-1, 2)
        if not p.filled or len(shape) < 3:
            out.ignored["lines"] = out.ignored.get("lines", 0) + 1
            continue
        if tm.all_filled:
            cat, occ = (p.type or "untyped"), True
        else:
            rule = tm.decide(p.type or "")
            if rule is None:
                out.unknown_types[p.type or "(no type)"] = out.unknown_types.get(p.type or "(no type)", 0) + 1
                continue
            cat, occ = rule.category, rule.occlude
        if not occ:
            out.ignored[cat] = out.ignored.get(cat, 0) + 1
            continue
        if box is not None:
            if len(shape) >= 2 and np.allclose(shape[0], shape[-1]):
                shape = shape[:-1]
            c = clip_polygon_to_box(shape, box)
            if len(c) < 3:
                out.outside += 1
                continue
            if len(c) != len(shape) or not np.allclose(c, shape):
                out.clipped += 1
            shape = c
        out.kept[cat] = out.kept.get(cat, 0) + 1
        out.occluding.append(PolygonShape(p.id, p.type, shape, True))
    return out


def clip_polygon_to_box(poly: np.ndarray, box: tuple[float, float, float, float]) -> np.ndarray:
    """Sutherland-Hodgman clip of a polygon to an axis-aligned box; (0, 2) when outside."""
    p = np.asarray(poly, dtype=float).reshape(-1, 2)
    if len(p) >= 2 and np.allclose(p[0], p[-1]):
        p = p[:-1]
    x0, y0, x1, y1 = box
    if (p[:, 0] >= x0).all() and (p[:, 0] <= x1).all() and (p[:, 1] >= y0).all() and (p[:, 1] <= y1).all():
        return p
    for axis, bound, keep_greater in ((0, x0, True), (0, x1, False), (1, y0, True), (1, y1, False)):
        if len(p) == 0:
            break
        q = np.roll(p, -1, axis=0)
        a_in = p[:, axis] >= bound if keep_greater else p[:, axis] <= bound
        b_in = q[:, axis] >= bound if keep_greater else q[:, axis] <= bound
        d = q[:, axis] - p[:, axis]
        t = np.where(np.abs(d) > 1e-12, (bound - p[:, axis]) / np.where(np.abs(d) > 1e-12, d, 1.0), 0.0)
        cross = p + t[:, None] * (q - p)
        pts = []
        for i in range(len(p)):  # per vertex of one polygon (a few dozen): not a grid hot path
            if a_in[i]:
                pts.append(p[i])
                if not b_in[i]:
                    pts.append(cross[i])
            elif b_in[i]:
                pts.append(cross[i])
        p = np.asarray(pts, dtype=float).reshape(-1, 2)
    return p
