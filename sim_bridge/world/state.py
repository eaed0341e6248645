"""The per-step vehicle table shared by the SUMO world, the sensors and ground truth.

A numpy structured array, one row per vehicle, map frame (ENU m, yaw rad CCW from +x),
reference point = footprint centre.
"""

from __future__ import annotations

import numpy as np

ID_LEN = 64

VEHICLE_DTYPE = np.dtype(
    [
        ("id", f"U{ID_LEN}"),  # SUMO vehicle id
        ("uid", np.int64),  # stable integer id (object id on the wire), 1..TRUE_ID_MAX
        ("station_id", np.int64),  # >0 for connected vehicles, 0 otherwise
        ("x", np.float64),
        ("y", np.float64),
        ("yaw", np.float64),
        ("vx", np.float64),
        ("vy", np.float64),
        ("speed", np.float64),
        ("yaw_rate", np.float64),
        ("length", np.float64),
        ("width", np.float64),
        ("connected", np.bool_),
        ("external", np.bool_),  # moved from outside (hybrid mode: a real vehicle's mirror)
        ("vtype", f"U{ID_LEN}"),
    ]
)

TRUE_ID_MAX = 59999  # object ids of real vehicles: 1..59999 (wire allows 0..65535)
FP_ID_BASE = 60000  # false positives: 60000..65535
FP_ID_SPAN = 65536 - FP_ID_BASE


def make_vehicles(rows) -> np.ndarray:
    """Build a vehicle table from dicts (missing fields default to 0 / False / '');
    handy for tests and for feeding sensors without SUMO."""
    a = np.zeros(len(rows), dtype=VEHICLE_DTYPE)
    for i, r in enumerate(rows):
        for k, v in r.items():
            a[k][i] = v
        if "uid" not in r:
            a["uid"][i] = i + 1
        if "speed" not in r:
            a["speed"][i] = float(np.hypot(a["vx"][i], a["vy"][i]))
        if "length" not in r:
            a["length"][i] = 4.5
        if "width" not in r:
            a["width"][i] = 1.8
    return a
