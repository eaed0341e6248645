"""The ego state of a recorded drive from GNSS: ``sensor_msgs/NavSatFix`` plus a heading source.

A fix gives the position only. The heading comes from ``sensor_msgs/Imu`` (its orientation's yaw,
ENU at the vehicle as REP 103 has it, turned into the world frame with the meridian
convergence; ``angular_velocity.z`` is the yaw rate) when an IMU topic is given, else from the
course over ground between consecutive fixes (kept while the vehicle moves slower than
``MIN_COURSE_SPEED``). Velocity is the difference of the last two fixes over their stamps.
The result is the same world-frame ego dict ``cp_agent.ros2.convert.ego_from_odometry`` makes,
so detections and the record go through the ROS 2 door's conversion unchanged.
"""

from __future__ import annotations

import math

from cp_schemas.geodesy import Origin

from ..ros2 import convert

NAVSAT = "sensor_msgs/msg/NavSatFix"
IMU = "sensor_msgs/msg/Imu"
MIN_COURSE_SPEED = 0.5
"""m/s: below this the course over ground is noise and the last heading is kept."""


def _std(v: float) -> float:
    return math.sqrt(v) if v > 0 and math.isfinite(v) else 0.0


class GnssEgo:
    """Fixes (and IMU headings) in, world-frame ego dicts out. ``frame`` is the WGS84 point of
    the ROS world frame's (0, 0): ``--ros-origin``, or the scenario's ``--origin``."""

    def __init__(self, frame: Origin) -> None:
        self.frame = frame
        self._imu: tuple[float, float, float] | None = None  # ENU yaw, yaw rate, yaw std
        self._last: tuple[int, float, float] | None = None  # t_ns, x, y
        self._yaw = 0.0

    def imu(self, msg) -> None:
        q = msg.orientation
        self._imu = (convert.yaw_of(q), float(msg.angular_velocity.z), _std(float(msg.orientation_covariance[8])))

    def fix(self, msg, t_ns: int) -> dict:
        """An ego dict for the fix; raises ``convert.RosRejected`` for a fix without position."""
        if int(msg.status.status) < 0:
            raise convert.RosRejected("no_fix", "NavSatFix status.status is STATUS_NO_FIX (-1): no position")
        lat, lon = float(msg.latitude), float(msg.longitude)
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
            raise convert.RosRejected("wrong_units", f"NavSatFix latitude/longitude {lat}, {lon} are not degrees")
        x, y = self.frame.to_local(lat, lon)
        vx = vy = 0.0
        if self._last is not None and t_ns > self._last[0]:
            dt = (t_ns - self._last[0]) / 1e9
            vx, vy = (x - self._last[1]) / dt, (y - self._last[2]) / dt
        self._last = (t_ns, x, y)
        yaw_rate = yaw_std = 0.0
        if self._imu is not None:
            self._yaw = self.frame.yaw_to_map(lat, lon, self._imu[0])
            yaw_rate, yaw_std = self._imu[1], self._imu[2]
        elif math.hypot(vx, vy) >= MIN_COURSE_SPEED:
            self._yaw = math.atan2(vy, vx)
        cov = msg.position_covariance
        return {
            "x": x,
            "y": y,
            "yaw": self._yaw,
            "vx": vx,
            "vy": vy,
            "yaw_rate": yaw_rate,
            "x_std": _std(float(cov[0])),
            "y_std": _std(float(cov[4])),
            "yaw_std": yaw_std,
        }
