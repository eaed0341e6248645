"""ETSI's numbers for station types and perceived-object classes (TS 102 894-2 CDD).

Both follow ``TrafficParticipantType``; ``cp_schemas.models`` re-exports them as part of the
wire contract, and ``cp_schemas.etsi.classes`` maps ``ObjectClass`` to ETSI's ``ObjectClass``.
"""

from __future__ import annotations

from enum import IntEnum


class StationType(IntEnum):
    """ETSI ITS station types (subset)."""

    UNKNOWN = 0
    PEDESTRIAN = 1
    CYCLIST = 2
    MOPED = 3
    MOTORCYCLE = 4
    PASSENGER_CAR = 5
    BUS = 6
    LIGHT_TRUCK = 7
    HEAVY_TRUCK = 8
    TRAILER = 9
    SPECIAL_VEHICLE = 10
    TRAM = 11
    ROAD_SIDE_UNIT = 15


class ObjectClass(IntEnum):
    """Perceived object classification, numbered one-to-one with ETSI (TS 102 894-2 CDD).

    0..14 are ETSI ``TrafficParticipantType`` numbers (the same numbering as ``StationType``);
    256 + n is ETSI ``OtherSubClass`` n. Each value has exactly one ETSI ``ObjectClass`` form
    and back (the table is ``cp_schemas.etsi.classes`` and docs/etsi-cpm.md). Protocol version 1
    numbered coarsely (1 = vehicle), which collided with ETSI's 1 = pedestrian.
    """

    UNKNOWN = 0
    PEDESTRIAN = 1
    CYCLIST = 2
    MOPED = 3
    MOTORCYCLE = 4
    PASSENGER_CAR = 5
    BUS = 6
    LIGHT_TRUCK = 7
    HEAVY_TRUCK = 8
    TRAILER = 9
    SPECIAL_VEHICLE = 10
    TRAM = 11
    LIGHT_VRU_VEHICLE = 12
    ANIMAL = 13
    AGRICULTURAL = 14
    OTHER_UNKNOWN = 256
    OTHER_SINGLE_OBJECT = 257
    OTHER_MULTIPLE_OBJECTS = 258
    OTHER_BULK_MATERIAL = 259
    # coarse names kept for readability; aliases of the ETSI numbers above
    VEHICLE = 5
    PERSON = 1
    OTHER = 257
