"""SUMO <-> map-frame conversions (pure numpy, scalar or array inputs).

SUMO reports `vehicle.getAngle` as a compass heading in degrees (0 = north, clockwise) and
`vehicle.getPosition` as the centre of the FRONT BUMPER. The map frame is ENU metres with yaw in
radians counter-clockwise from +x, positions are footprint centres.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "wrap_angle",
    "sumo_angle_to_yaw",
    "yaw_to_sumo_angle",
    "front_to_centre",
    "centre_to_front",
    "velocity_from_speed",
]


def wrap_angle(a):
    """Wrap radians to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi  # [-pi, pi)
    w = np.where(w <= -np.pi, w + 2.0 * np.pi, w)
    return w if w.ndim else float(w)


def sumo_angle_to_yaw(angle_deg):
    """SUMO angle (deg, clockwise from north) -> yaw (rad, CCW from +x), in (-pi, pi]."""
    return wrap_angle(np.radians(90.0 - np.asarray(angle_deg, dtype=float)))


def yaw_to_sumo_angle(yaw):
    """Yaw (rad, CCW from +x) -> SUMO angle in degrees, [0, 360)."""
    a = np.mod(90.0 - np.degrees(np.asarray(yaw, dtype=float)), 360.0)
    a = np.where(np.isclose(a, 360.0), 0.0, a)
    return a if a.ndim else float(a)


def front_to_centre(x, y, yaw, length):
    """Front-bumper position -> footprint centre: centre = front - (L/2)(cos yaw, sin yaw)."""
    yaw = np.asarray(yaw, dtype=float)
    h = 0.5 * np.asarray(length, dtype=float)
    cx = np.asarray(x, dtype=float) - h * np.cos(yaw)
    cy = np.asarray(y, dtype=float) - h * np.sin(yaw)
    if cx.ndim == 0:
        return float(cx), float(cy)
    return cx, cy


def centre_to_front(x, y, yaw, length):
    """Footprint centre -> front-bumper position (what `vehicle.moveToXY` expects)."""
    yaw = np.asarray(yaw, dtype=float)
    h = 0.5 * np.asarray(length, dtype=float)
    fx = np.asarray(x, dtype=float) + h * np.cos(yaw)
    fy = np.asarray(y, dtype=float) + h * np.sin(yaw)
    if fx.ndim == 0:
        return float(fx), float(fy)
    return fx, fy


def velocity_from_speed(speed, yaw):
    """Speed along the heading -> (vx, vy) in the map frame."""
    speed = np.asarray(speed, dtype=float)
    yaw = np.asarray(yaw, dtype=float)
    vx, vy = speed * np.cos(yaw), speed * np.sin(yaw)
    if vx.ndim == 0:
        return float(vx), float(vy)
    return vx, vy
