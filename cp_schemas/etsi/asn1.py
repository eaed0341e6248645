"""ETSI's CPM ASN.1, compiled once (asn1tools, UPER) from the user's own copy of the modules.

The project ships no ETSI file: point ``--asn1-dir`` or ``CP_ETSI_ASN1`` at a directory with
TS 103 324 V2.1.1's five CPM modules and the TS 102 894-2 CDD (V2.4.1, major version 4).

Two asn1tools pitfalls are handled here, in memory, never by editing the user's files:

* **Value-set constraint.** ``ObjectClass.vehicleSubClass`` is
  ``TrafficParticipantType (unknown|passengerCar..tram|agricultural)``. asn1tools encodes the
  union as if it were a contiguous range starting at its lowest member's *name position* and
  then cannot decode its own output. X.691 (PER) says a union of single values and ranges is
  PER-visible with the effective constraint = the smallest range holding them, here ``(0..14)``
  (4 bits). We rewrite every such named-value union to that numeric range and keep the
  original value set, which ``values_allowed`` checks separately (PER cannot).
* **Open types and JER.** ``WrappedCpmContainer.containerData`` is an information-object open
  type; asn1tools' UPER treats it as the octets of the inner encoding (two-pass encoding, done
  by ``cp_schemas.etsi.codec``), and its JER compiler fails on it ("Type 'OpenType' not found").
  The readable form is therefore the project's JSON CPM (or ``codec.to_readable``), not JER.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from ..errors import Unavailable

ENV = "CP_ETSI_ASN1"
MODULES = (
    "CPM-PDU-Descriptions",
    "CPM-OriginatingStationContainers",
    "CPM-SensorInformationContainer",
    "CPM-PerceptionRegionContainer",
    "CPM-PerceivedObjectContainer",
    "ETSI-ITS-CDD",
)


class Asn1Missing(Unavailable):
    """No usable ETSI ASN.1 directory: the message says where we looked and what to do."""


def find_dir(asn1_dir: str | os.PathLike[str] | None = None) -> Path:
    """The ASN.1 directory: the argument, else ``$CP_ETSI_ASN1``; Asn1Missing if neither works."""
    raw = asn1_dir if asn1_dir not in (None, "") else os.environ.get(ENV)
    if not raw:
        raise Asn1Missing(
            f"no ETSI ASN.1 directory: pass --asn1-dir DIR or set {ENV}=DIR (a copy of ETSI "
            "TS 103 324 V2.1.1 CPM modules + TS 102 894-2 CDD; the project does not ship them)"
        )
    d = Path(raw).expanduser()
    if not d.is_dir() or not sorted(d.glob("*.asn")):
        raise Asn1Missing(f"ETSI ASN.1 directory {d} has no .asn files")
    return d.resolve()


@dataclass(frozen=True)
class ValueSet:
    """A named-value union the PER range stands in for (checked by ``values_allowed``)."""

    where: str
    allowed: frozenset[int]
    per_range: tuple[int, int]


def _resolve_value(v: str | int, named: dict[str, int]) -> int:
    return named[v] if isinstance(v, str) else int(v)


def patch_value_sets(parsed: dict[str, Any]) -> list[ValueSet]:
    """Rewrite named-value unions in member constraints to their PER-effective range, in place."""
    fixed: list[ValueSet] = []
    for mod in parsed.values():
        for type_name, t in mod.get("types", {}).items():
            for m in t.get("members", []) or []:
                if not isinstance(m, dict) or "restricted-to" not in m:
                    continue
                rt = m["restricted-to"]
                if not any(
                    isinstance(x, str) or (isinstance(x, list) and any(isinstance(y, str) for y in x)) for x in rt
                ):
                    continue
                base = mod["types"].get(m["type"], {})
                named = base.get("named-numbers", {})
                allowed: set[int] = set()
                for x in rt:
                    if isinstance(x, (list, tuple)):
                        lo, hi = (_resolve_value(y, named) for y in x)
                        allowed.update(range(lo, hi + 1))
                    else:
                        allowed.add(_resolve_value(x, named))
                rng = (min(allowed), max(allowed))
                m["restricted-to"] = [rng]
                fixed.append(ValueSet(f"{type_name}.{m['name']}", frozenset(allowed), rng))
    return fixed


@dataclass(frozen=True)
class Spec:
    """A compiled CPM specification and the value sets PER could not check."""

    compiled: Any  # asn1tools.compiler.Specification
    directory: Path
    value_sets: tuple[ValueSet, ...]

    def values_allowed(self, where: str) -> frozenset[int] | None:
        for v in self.value_sets:
            if v.where == where:
                return v.allowed
        return None


def parse(directory: Path) -> dict[str, Any]:
    import asn1tools

    files = sorted(str(p) for p in directory.glob("*.asn"))
    parsed: dict[str, Any] = asn1tools.parse_files(files, encoding="latin-1")
    missing = [m for m in MODULES if m not in parsed]
    if missing:
        raise Asn1Missing(f"{directory}: modules {', '.join(missing)} not found (need TS 103 324 V2.1.1 + CDD)")
    return parsed


@lru_cache(maxsize=4)
def _compile(directory: Path, numeric_enums: bool) -> Spec:
    import asn1tools

    parsed = parse(directory)
    fixed = patch_value_sets(parsed)
    compiled = asn1tools.compile_dict(parsed, "uper", numeric_enums=numeric_enums)
    return Spec(compiled, directory, tuple(fixed))


def load(asn1_dir: str | os.PathLike[str] | None = None, *, numeric_enums: bool = True) -> Spec:
    """Compile (once per directory and option) the CPM specification for UPER."""
    return _compile(find_dir(asn1_dir), numeric_enums)
