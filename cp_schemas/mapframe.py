"""The scenario's geo-reference: where the local map frame sits on the Earth, on ``cp/<s>/map``.

Every position on the bus is in metres of one local East-North-Up map frame. ``MapFrame``
says where that frame's (0, 0) is in WGS84, so any receiver (an ETSI bridge, a real vehicle,
a viewer) can turn map metres into latitude/longitude and back (``cp_schemas.geodesy.Origin``
does the exact ellipsoid maths), and how to turn the run's clock into UTC.

The message is *retained* (``cp_schemas.map_service``): the publisher answers Zenoh queries on
the key with the current frame (a late joiner asks once, ``fetch``) and also re-publishes it
periodically, so every recording of ``cp/<s>/**`` holds it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator

from . import models

ORIGIN_FILE = "origin.json"
"""Sidecar file next to a scenario's .sumocfg: ``{"lat": .., "lon": .., "alt": ..}``."""


class GeoPoint(models.Strict):
    """A WGS84 point: degrees and metres above the ellipsoid."""

    lat: Annotated[float, Field(ge=-90.0, le=90.0, allow_inf_nan=False)]
    lon: Annotated[float, Field(ge=-180.0, le=180.0, allow_inf_nan=False)]
    alt: Annotated[float, Field(ge=-1000.0, le=10000.0, allow_inf_nan=False)] = 0.0

    def as_text(self) -> str:
        return f"{self.lat:.9f},{self.lon:.9f},{self.alt:.3f}"


class MapFrame(models.Strict):
    """Geo-reference of one scenario's map frame (the ``cp/<s>/map`` message)."""

    protocol_version: int = models.PROTOCOL_VERSION
    scenario: Annotated[str, Field(max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
    frame_id: Literal["map"] = "map"
    convention: Literal["enu"] = Field("enu", description="x east, y north, yaw CCW from +x, metres")
    origin: GeoPoint = Field(description="WGS84 point of map (0, 0)")
    origin_source: Literal["cli", "scenario", "message"] = Field(
        description="cli: --origin; scenario: the scenario's origin.json; message: forwarded"
    )
    utc_offset_ns: Annotated[int, Field(ge=0, lt=2**63)] = Field(
        0, description="UTC ns = run-clock ns + this (0 when the run's stamps already are UTC)"
    )
    classification: Literal["etsi-cdd"] = Field(
        "etsi-cdd", description="ObjectClass numbers are ETSI TS 102 894-2 TrafficParticipantType/OtherSubClass"
    )

    @field_validator("protocol_version")
    @classmethod
    def _version(cls, v: int) -> int:
        return models.Header._version(v)


def origin_numbers(text: str) -> tuple[float, ...]:
    """``LAT,LON[,ALT]`` -> numbers; ValueError with the fix on bad text (shared by every --origin)."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) not in (2, 3):
        raise ValueError(f"--origin wants LAT,LON[,ALT], got {text!r}")
    try:
        return tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--origin wants numbers LAT,LON[,ALT], got {text!r}") from None


def parse_origin(text: str) -> GeoPoint:
    """``LAT,LON[,ALT]`` (degrees, metres) -> GeoPoint."""
    return GeoPoint(**dict(zip(("lat", "lon", "alt"), origin_numbers(text), strict=False)))


def scenario_origin(sumocfg: Path) -> GeoPoint | None:
    """The origin declared beside a scenario's .sumocfg (``origin.json``), or None."""
    p = Path(sumocfg).parent / ORIGIN_FILE
    if not p.is_file():
        return None
    try:
        return GeoPoint.model_validate(json.loads(p.read_text()))
    except (ValueError, OSError) as e:
        raise ValueError(f'{p}: not a valid origin ({e}); want {{"lat": .., "lon": .., "alt": ..}}') from None


def resolve(scenario: str, sumocfg: Path | None, cli_origin: str | None, utc_offset_ns: int = 0) -> MapFrame | None:
    """The run's MapFrame: ``--origin`` first, then the scenario's origin.json; None if neither."""
    if cli_origin:
        return MapFrame(
            scenario=scenario, origin=parse_origin(cli_origin), origin_source="cli", utc_offset_ns=utc_offset_ns
        )
    point = scenario_origin(sumocfg) if sumocfg is not None else None
    if point is None:
        return None
    return MapFrame(scenario=scenario, origin=point, origin_source="scenario", utc_offset_ns=utc_offset_ns)
