"""Real vehicles in the loop: record format v1, WGS84 conversion, input checks, Python API.

See docs/real-vehicle.md. ``RealVehicleAdapter`` is the Python API; ``cp-agent --source real``
the process (stdin, UDP, TCP, Zenoh inputs).
"""

from .adapter import RealVehicleAdapter
from .convert import record_to_view
from .geo import Origin
from .intake import GateConfig, Intake
from .record import RECORD_VERSION, EgoRecord, ObjectRecord, RealRecord, validate_record

__all__ = [
    "RealVehicleAdapter",
    "Origin",
    "GateConfig",
    "Intake",
    "RECORD_VERSION",
    "EgoRecord",
    "ObjectRecord",
    "RealRecord",
    "record_to_view",
    "validate_record",
]
