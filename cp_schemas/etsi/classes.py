"""ObjectClass <-> ETSI ``ObjectClass`` (CDD CHOICE), one-to-one.

The project's numbers are ETSI's (``cp_schemas.models.ObjectClass``): 0..14 are
``TrafficParticipantType``, 256 + n is ``OtherSubClass`` n. ETSI puts some of them in the
``vehicleSubClass`` alternative (its value set: unknown, passengerCar..tram, agricultural)
and the vulnerable road users in ``vruSubClass`` with a profile; this table fixes one ETSI
form per project class, and reading uses the same table backwards, so
project -> ETSI -> project and ETSI -> project -> ETSI are both identities on these forms.

ETSI forms outside the table (other VRU sub-profiles, VRU clusters) are read as the class of
their profile (e.g. any bicyclist sub-profile -> CYCLIST) or, for ``groupSubClass``, not at all
(the next classification entry is used; none left: UNKNOWN). docs/etsi-cpm.md has the table.
"""

from __future__ import annotations

from typing import Any

from ..models import ObjectClass as C

VEHICLE_SUBCLASS = {
    C.UNKNOWN,
    C.PASSENGER_CAR,
    C.BUS,
    C.LIGHT_TRUCK,
    C.HEAVY_TRUCK,
    C.TRAILER,
    C.SPECIAL_VEHICLE,
    C.TRAM,
    C.AGRICULTURAL,
}

# project class -> (vruSubClass alternative, sub-profile number)
VRU_FORMS: dict[C, tuple[str, int]] = {
    C.PEDESTRIAN: ("pedestrian", 0),  # VruSubProfilePedestrian unavailable
    C.CYCLIST: ("bicyclistAndLightVruVehicle", 1),  # bicyclist
    C.LIGHT_VRU_VEHICLE: ("bicyclistAndLightVruVehicle", 0),  # unavailable
    C.MOPED: ("motorcyclist", 1),  # moped
    C.MOTORCYCLE: ("motorcyclist", 2),  # motorcycle
    C.ANIMAL: ("animal", 0),  # VruSubProfileAnimal unavailable
}
_VRU_BACK = {v: k for k, v in VRU_FORMS.items()}
_VRU_PROFILE_DEFAULT = {
    "pedestrian": C.PEDESTRIAN,
    "bicyclistAndLightVruVehicle": C.CYCLIST,
    "motorcyclist": C.MOTORCYCLE,
    "animal": C.ANIMAL,
}
OTHER_BASE = 256


def to_etsi(c: C) -> tuple[str, Any]:
    """The asn1tools value of ETSI ``ObjectClass`` for a project class."""
    c = C(c)
    if c in VEHICLE_SUBCLASS:
        return ("vehicleSubClass", int(c))
    if c in VRU_FORMS:
        alt, sub = VRU_FORMS[c]
        return ("vruSubClass", (alt, sub))
    return ("otherSubClass", int(c) - OTHER_BASE)


def from_etsi(value: tuple[str, Any], vehicle_set: frozenset[int] | None = None) -> C | None:
    """A project class for an ETSI ``ObjectClass`` value; None if it has none (VRU cluster)."""
    alt, inner = value
    if alt == "vehicleSubClass":
        allowed = vehicle_set if vehicle_set is not None else frozenset(int(x) for x in VEHICLE_SUBCLASS)
        if int(inner) not in allowed:
            raise ValueError(f"vehicleSubClass {inner} is outside ETSI's value set {sorted(allowed)}")
        return C(int(inner))
    if alt == "vruSubClass":
        profile, sub = inner
        return _VRU_BACK.get((profile, int(sub)), _VRU_PROFILE_DEFAULT.get(profile))
    if alt == "otherSubClass":
        try:
            return C(OTHER_BASE + int(inner))
        except ValueError:
            return C.OTHER_UNKNOWN
    return None


def table() -> list[tuple[int, str, str]]:
    """(project number, project name, ETSI form) for the docs and tests."""
    rows = []
    for c in sorted(set(C), key=int):
        alt, inner = to_etsi(c)
        form = f"{alt}: {inner[0]} / sub-profile {inner[1]}" if isinstance(inner, tuple) else f"{alt}: {inner}"
        rows.append((int(c), c.name, form))
    return rows
