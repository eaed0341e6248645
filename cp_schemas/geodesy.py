"""WGS84 <-> local ENU map frame, exact (ellipsoid -> ECEF -> ENU tangent plane), pure numpy.

The local map frame is an East-North-Up tangent plane at a configured origin
(``--origin LAT,LON[,ALT]``). Positions go geodetic -> ECEF -> ENU exactly, so there is no
flat-earth approximation error; the only approximation is that "up" is dropped (the map is
2-D), which moves a point by ~d^2/(2R) in height only (8 cm at 1 km, not in x/y).

Headings and velocities are given at the vehicle, in the vehicle's own local ENU
(north/east at that point). They are rotated into the origin's ENU through ECEF, so
meridian convergence (about dlon*sin(lat), 1e-4 rad per km at mid latitudes) is handled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

# WGS84 ellipsoid
A = 6378137.0
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)
B = A * (1.0 - F)
EP2 = (A * A - B * B) / (B * B)


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike = 0.0) -> NDArray[np.float64]:
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    h = np.asarray(alt_m, dtype=float)
    s, c = np.sin(lat), np.cos(lat)
    n = A / np.sqrt(1.0 - E2 * s * s)
    return np.stack([(n + h) * c * np.cos(lon), (n + h) * c * np.sin(lon), (n * (1.0 - E2) + h) * s], axis=-1)


def ecef_to_geodetic(xyz: ArrayLike) -> tuple[Any, Any, Any]:
    """ECEF -> (lat_deg, lon_deg, alt_m), Bowring's method with two refinements (sub-mm)."""
    xyz = np.asarray(xyz, dtype=float)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    th = np.arctan2(z * A, p * B)
    lat = np.arctan2(z + EP2 * B * np.sin(th) ** 3, p - E2 * A * np.cos(th) ** 3)
    for _ in range(2):
        n = A / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - E2 * n / (n + h)))
    n = A / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
    h = p / np.cos(lat) - n
    return np.degrees(lat), np.degrees(lon), h


def enu_basis(lat_deg: float, lon_deg: float) -> NDArray[np.float64]:
    """Rows: east, north, up unit vectors in ECEF at (lat, lon)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])


@dataclass(frozen=True)
class Origin:
    """The local map frame's origin: map (0, 0) is at (lat, lon, alt)."""

    lat: float
    lon: float
    alt: float = 0.0
    # derived in __post_init__ (not arguments, not compared): the origin in ECEF and its ENU basis
    _ecef: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _R: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (-90.0 <= self.lat <= 90.0) or not (-180.0 <= self.lon <= 180.0):
            raise ValueError(f"origin lat/lon out of range: {self.lat}, {self.lon}")
        if not -1000.0 <= self.alt <= 10000.0:
            raise ValueError(f"origin altitude {self.alt} m out of range")
        object.__setattr__(self, "_ecef", geodetic_to_ecef(self.lat, self.lon, self.alt))
        object.__setattr__(self, "_R", enu_basis(self.lat, self.lon))

    @classmethod
    def parse(cls, text: str) -> Origin:
        """``LAT,LON[,ALT]`` in degrees (and metres)."""
        from cp_schemas.mapframe import origin_numbers

        return cls(*origin_numbers(text))

    def to_local(self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike | None = None) -> tuple[Any, Any]:
        """(x east, y north) metres in the map frame. Altitude defaults to the origin's."""
        alt = self.alt if alt_m is None else alt_m
        d = geodetic_to_ecef(lat_deg, lon_deg, alt) - self._ecef
        enu = d @ self._R.T
        x, y = enu[..., 0], enu[..., 1]
        if np.ndim(x) == 0:
            return float(x), float(y)
        return x, y

    def to_geodetic(self, x: ArrayLike, y: ArrayLike, up: ArrayLike = 0.0) -> tuple[Any, Any, Any]:
        """Map frame (x, y[, up]) -> (lat, lon, alt): the exact inverse of ``to_local``."""
        enu = np.stack(np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(up, float)), -1)
        xyz = self._ecef + enu @ self._R
        return ecef_to_geodetic(xyz)

    def rotate_from(self, lat_deg: float, lon_deg: float, east: float, north: float) -> tuple[float, float]:
        """A horizontal vector given in the local ENU at (lat, lon) -> the map frame's (x, y)."""
        v = enu_basis(lat_deg, lon_deg)[:2].T @ np.array([east, north])  # ECEF
        e = self._R @ v
        return float(e[0]), float(e[1])

    def vectors_to_map(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike, east: ArrayLike, north: ArrayLike
    ) -> tuple[Any, Any]:
        """Vectorised ``rotate_from``: arrays of horizontal vectors at (lat, lon) -> map (x, y)."""
        lat, lon = np.radians(np.asarray(lat_deg, float)), np.radians(np.asarray(lon_deg, float))
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        e, n = np.asarray(east, float), np.asarray(north, float)
        # ECEF vector = e * east_hat + n * north_hat at each point
        v = np.stack([-so * e - sl * co * n, co * e - sl * so * n, cl * n], axis=-1)
        m = v @ self._R.T
        return m[..., 0], m[..., 1]

    def yaw_from_heading(self, lat_deg: float, lon_deg: float, heading_deg: float) -> float:
        """Compass heading (deg, 0 = north, clockwise) at (lat, lon) -> map yaw (rad, CCW from +x)."""
        h = math.radians(heading_deg)
        ex, ey = self.rotate_from(lat_deg, lon_deg, math.sin(h), math.cos(h))
        return math.atan2(ey, ex)

    def yaw_to_map(self, lat_deg: float, lon_deg: float, yaw_local: float) -> float:
        """ENU yaw at (lat, lon) (rad CCW from east there) -> map yaw."""
        ex, ey = self.rotate_from(lat_deg, lon_deg, math.cos(yaw_local), math.sin(yaw_local))
        return math.atan2(ey, ex)

    def vectors_from_map(self, lat_deg: float, lon_deg: float, x: ArrayLike, y: ArrayLike) -> tuple[Any, Any]:
        """Inverse of ``vectors_to_map``: map-frame horizontal vectors -> (east, north) at (lat, lon)."""
        v = np.stack(np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), 0.0), -1) @ self._R
        en = v @ enu_basis(lat_deg, lon_deg)[:2].T
        return en[..., 0], en[..., 1]
