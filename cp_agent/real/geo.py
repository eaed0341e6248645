"""WGS84 <-> local ENU map frame: the geodesy lives with the wire contract
(``cp_schemas.geodesy``, which the ETSI codec and the map frame use too); re-exported here."""

from cp_schemas.geodesy import E2, EP2, A, B, F, Origin, ecef_to_geodetic, enu_basis, geodetic_to_ecef

__all__ = ["A", "B", "E2", "EP2", "F", "Origin", "ecef_to_geodetic", "enu_basis", "geodetic_to_ecef"]
