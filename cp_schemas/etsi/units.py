"""ETSI units and special values (TS 102 894-2 CDD V2.4.1), both ways, whole-array safe.

Each ``q_*`` turns a project value into ETSI's integer the way the CDD says: round to the
unit, ``outOfRange`` where the type has one, ``unavailable`` for "not known"; each ``v_*`` is the
inverse. Confidences: the project carries one-sigma standard deviations, ETSI 95 % bounds
(factor 1.96 for a normal distribution); a project std of 0 means "not given" and maps to
``unavailable``. Values a type cannot represent and that have no ``outOfRange`` raise
``Unrepresentable`` (the standard gives no way to send them).
"""

from __future__ import annotations

import math

Z95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal

# TimestampIts: TAI milliseconds since 2004-01-01T00:00:00.000 UTC. Unix time (UTC) of the
# epoch, and the leap seconds inserted since (TAI - UTC was 32 s at the epoch).
ITS_EPOCH_UNIX_MS = 1_072_915_200_000
LEAP_SECONDS_UNIX_S = (1_136_073_600, 1_230_768_000, 1_341_100_800, 1_435_708_800, 1_483_228_800)
TIMESTAMP_MAX = 4_398_046_511_103


class Unrepresentable(ValueError):
    """A value outside what an ETSI type can carry and without an ``outOfRange`` code;
    ``field``: the project CPM's field that holds it."""

    def __init__(self, message: str, field: str) -> None:
        super().__init__(message)
        self.field = field


def _leaps_before(unix_s: float) -> int:
    return sum(1 for t in LEAP_SECONDS_UNIX_S if unix_s >= t)


def its_timestamp(utc_ns: int) -> int:
    """UTC ns since the Unix epoch -> TimestampIts (ms, rounded)."""
    ms = (int(utc_ns) + 500_000) // 1_000_000
    its = ms - ITS_EPOCH_UNIX_MS + 1000 * _leaps_before(ms / 1000)
    if not 0 <= its <= TIMESTAMP_MAX:
        raise Unrepresentable(
            f"time {utc_ns} ns is before 2004 or beyond TimestampIts: is the clock offset set?",
            "header.generation_time_ns",
        )
    return its


def utc_ns(its_ms: int) -> int:
    """TimestampIts -> UTC ns since the Unix epoch (inverse of ``its_timestamp`` at ms)."""
    ms = int(its_ms) + ITS_EPOCH_UNIX_MS
    ms -= 1000 * _leaps_before((ms - 1000 * _leaps_before(ms / 1000)) / 1000)
    return ms * 1_000_000


def q_int(value: float, unit: float, lo: int, hi: int, what: str) -> int:
    """Round to ``unit``; outside [lo, hi] is Unrepresentable (types without outOfRange)."""
    v = int(round(value / unit))
    if not lo <= v <= hi:
        raise Unrepresentable(
            f"{what} {value:g} is outside what ETSI can carry ({lo * unit:g}..{hi * unit:g})", what.replace(" ", ".")
        )
    return v


def q_signed_oor(value: float, unit: float, lo: int, hi: int) -> int:
    """Signed value with negativeOutOfRange = lo and positiveOutOfRange = hi."""
    v = int(round(value / unit))
    return lo if v <= lo else hi if v >= hi else v


def q_confidence(std: float, unit: float, hi_valid: int, out_of_range: int, unavailable: int) -> int:
    """One-sigma std -> 95 % confidence code (1..hi_valid, outOfRange, unavailable for std 0)."""
    if std <= 0.0:
        return unavailable
    v = int(math.ceil(Z95 * std / unit - 1e-9))
    return max(1, v) if v <= hi_valid else out_of_range


def v_confidence(code: int, unit: float, out_of_range: int, unavailable: int) -> float:
    """95 % confidence code -> one-sigma std; unavailable -> 0 ("not given"), outOfRange -> its bound."""
    if code == unavailable:
        return 0.0
    if code == out_of_range:
        return out_of_range * unit / Z95
    return code * unit / Z95


def q_angle(rad: float) -> int:
    """Angle (rad) -> 0.1 degree units in 0..3599."""
    return int(round(math.degrees(rad) * 10.0)) % 3600


def v_angle(code: int) -> float:
    """0.1 degree units -> radians in (-pi, pi]."""
    a = math.radians(code / 10.0)
    return a - 2 * math.pi if a > math.pi else a


def q_dimension(m: float) -> int:
    """ObjectDimensionValue: 0.1 m, 1..254, outOfRange 255 (ETSI has no 0: at least 0.1 m)."""
    v = int(round(m * 10.0))
    return 255 if v >= 255 else max(1, v)


def v_dimension(code: int, default: float) -> float:
    if code == 256:
        return default
    return code / 10.0
