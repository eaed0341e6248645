"""``etsi_its_cpm_ts_msgs`` (the ROS 2 CPM messages of the etsi_its_messages project), made from
the user's ETSI ASN.1 and registered with rosbags, so a ROS 2 vehicle's CPM topic decodes
without a ROS install and without shipping any ETSI-derived file.

Those ROS messages are generated from the ASN.1 by fixed rules, which this module applies to
the same modules (a CDR layout depends only on the field list):

* INTEGER type -> ``<smallest int type of its range> value``; ENUMERATED -> ``uint8 value``;
  BIT STRING -> ``uint8[] value`` + ``uint8 bits_unused``; OCTET STRING -> ``uint8[] value``;
  a type that renames another -> ``<Other> value``.
* SEQUENCE -> its members in order, names in snake_case; an OPTIONAL member is followed by
  ``bool <name>_is_present``; built-in member types (INTEGER, BOOLEAN) are inlined.
* CHOICE -> ``uint8 choice`` then every alternative (index = position among the root alternatives).
* SEQUENCE OF X -> ``X[] array``.
* the CPM's open type ``WrappedCpmContainer.containerData`` -> one field per container type,
  ``container_data_<snake name>``, chosen by ``container_id``.

The layout matches etsi_its_cpm_ts_msgs built from the *same* ASN.1 version (the CDD changes
fields between versions). ``to_asn1`` turns a decoded message into asn1tools' value form, so
``cp_schemas.etsi`` converts it like a UPER CPM.
"""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path
from typing import Any

PACKAGE = "etsi_its_cpm_ts_msgs"
ROOT_TYPE = "CollectivePerceptionMessage"
CONTAINERS = (
    "OriginatingVehicleContainer",
    "OriginatingRsuContainer",
    "SensorInformationContainer",
    "PerceptionRegionContainer",
    "PerceivedObjectContainer",
)  # containerId 1..5
_BUILTIN = {
    "INTEGER",
    "BOOLEAN",
    "ENUMERATED",
    "BIT STRING",
    "OCTET STRING",
    "IA5String",
    "UTF8String",
    "NumericString",
    "VisibleString",
}


def snake(name: str) -> str:
    s = re.sub(r"(?<=[a-z0-9])([A-Z])", r"_\1", name.replace("-", "_"))
    return s.lower()


def _int_type(lo: int, hi: int) -> str:
    for bits in (8, 16, 32, 64):
        if lo >= 0 and hi < 2**bits:
            return f"uint{bits}"
        if lo < 0 and -(2 ** (bits - 1)) <= lo and hi < 2 ** (bits - 1):
            return f"int{bits}"
    return "int64"


def _range(t: dict) -> tuple[int, int]:
    rt = [r for r in t.get("restricted-to", []) if r is not None]
    nums = [v for r in rt for v in (r if isinstance(r, tuple) else (r,)) if isinstance(v, int)]
    return (min(nums), max(nums)) if nums else (-(2**63), 2**63 - 1)


class _Schema:
    """The ASN.1 type table (all modules merged; names are unique in the CPM's modules)."""

    def __init__(self, parsed: dict) -> None:
        self.types: dict[str, dict] = {}
        for mod in parsed.values():
            self.types.update(mod.get("types", {}))

    def msg_text(self, name: str) -> tuple[str, list[str]]:
        """The .msg text of one type and the user types it refers to."""
        t = self.types[name]
        kind = t["type"]
        lines: list[str] = []
        deps: list[str] = []

        def field(member: dict, fname: str) -> None:
            mt = member["type"]
            if mt == "INTEGER":
                lines.append(f"{_int_type(*_range(member))} {fname}")
            elif mt == "BOOLEAN":
                lines.append(f"bool {fname}")
            elif mt.endswith(".&id"):
                lines.append(f"CpmContainerId {fname}")
                deps.append("CpmContainerId")
            elif mt.endswith(".&Type"):
                for c in CONTAINERS:
                    lines.append(f"{c} {fname}_{snake(c)}")
                    deps.append(c)
            elif mt in _BUILTIN:
                raise NotImplementedError(f"{name}.{fname}: inline {mt}")
            else:
                lines.append(f"{mt} {fname}")
                deps.append(mt)

        if kind == "INTEGER":
            lines.append(f"{_int_type(*_range(t))} value")
        elif kind == "ENUMERATED":
            lines.append("uint8 value")
        elif kind == "BOOLEAN":
            lines.append("bool value")
        elif kind == "BIT STRING":
            lines += ["uint8[] value", "uint8 bits_unused"]
        elif kind == "OCTET STRING":
            lines.append("uint8[] value")
        elif kind in ("IA5String", "UTF8String", "NumericString", "VisibleString"):
            lines.append("string value")
        elif kind == "SEQUENCE OF":
            el = t["element"]["type"]
            lines.append(f"{el}[] array")
            deps.append(el)
        elif kind in ("SEQUENCE", "CHOICE"):
            if kind == "CHOICE":
                lines.append("uint8 choice")
            for m in t["members"]:
                if m is None:
                    continue
                fname = snake(m["name"])
                field(m, fname)
                if m.get("optional") or "default" in m:
                    lines.append(f"bool {fname}_is_present")
        else:  # a renamed (maybe constrained) user type
            lines.append(f"{kind} value")
            deps.append(kind)
        return "\n".join(lines) + "\n", deps


@lru_cache(maxsize=4)
def _schema(asn1_dir: Path) -> _Schema:
    from cp_schemas.etsi import asn1

    parsed = asn1.parse(Path(asn1_dir))
    asn1.patch_value_sets(parsed)  # the PER ranges (same layout: ROS carries the number)
    return _Schema(parsed)


@lru_cache(maxsize=4)
def definitions(asn1_dir: Path) -> dict[str, str]:
    """{``etsi_its_cpm_ts_msgs/msg/<Type>``: .msg text} for every type a CPM reaches."""
    schema = _schema(Path(asn1_dir))
    out: dict[str, str] = {}
    todo = [ROOT_TYPE]
    while todo:
        name = todo.pop()
        key = f"{PACKAGE}/msg/{name}"
        if key in out:
            continue
        text, deps = schema.msg_text(name)
        out[key] = "\n".join(_qualify(line) for line in text.splitlines()) + "\n"
        todo += deps
    return out


def _qualify(line: str) -> str:
    """``Type name`` -> ``etsi_its_cpm_ts_msgs/Type name`` for user types (rosbags resolves them)."""
    typ, _, rest = line.partition(" ")
    base = typ[:-2] if typ.endswith("[]") else typ
    if base[0].isupper():
        return f"{PACKAGE}/{typ} {rest}"
    return line


def register(typestore, asn1_dir: Path) -> str:
    """Register the CPM types with a rosbags typestore; returns the CPM's type name."""
    from rosbags.typesys import get_types_from_msg

    defs = definitions(Path(asn1_dir))
    root = f"{PACKAGE}/msg/{ROOT_TYPE}"
    if root not in typestore.fielddefs:
        add: dict = {}
        for name, text in defs.items():
            add.update(get_types_from_msg(text, name))
        typestore.register(add)
    return root


def to_asn1(msg, asn1_dir: Path):
    """A decoded ROS CPM (rosbags object) -> asn1tools' value of CollectivePerceptionMessage,
    with containers decoded (not as open-type octets)."""
    return _value(_schema(Path(asn1_dir)), ROOT_TYPE, msg)


def _value(schema: _Schema, name: str, msg):
    t = schema.types[name]
    kind = t["type"]
    if kind in ("INTEGER", "ENUMERATED", "BOOLEAN", "OCTET STRING") or kind in _BUILTIN - {"BIT STRING"}:
        v = msg.value
        return bytes(v) if kind == "OCTET STRING" else (int(v) if kind != "BOOLEAN" else bool(v))
    if kind == "BIT STRING":
        data = bytes(msg.value)
        return data, len(data) * 8 - int(msg.bits_unused)
    if kind == "SEQUENCE OF":
        return [_value(schema, t["element"]["type"], x) for x in msg.array]
    members = [m for m in t.get("members", []) if m is not None] if kind in ("SEQUENCE", "CHOICE") else None
    if members is None:
        return _value(schema, kind, msg.value)
    if kind == "CHOICE":
        m = members[int(msg.choice)]
        return m["name"], _member(schema, m, getattr(msg, snake(m["name"])))
    out: dict[str, Any] = {}
    for m in members:
        fname = snake(m["name"])
        if (m.get("optional") or "default" in m) and not getattr(msg, f"{fname}_is_present"):
            continue
        if m["type"].endswith(".&Type"):
            cid = out["containerId"]
            out[m["name"]] = _value(schema, CONTAINERS[cid - 1], getattr(msg, f"{fname}_{snake(CONTAINERS[cid - 1])}"))
            continue
        out[m["name"]] = _member(schema, m, getattr(msg, fname))
    return out


def _member(schema: _Schema, m: dict, v):
    mt = m["type"]
    if mt == "INTEGER":
        return int(v)
    if mt == "BOOLEAN":
        return bool(v)
    if mt.endswith(".&id"):
        return int(v.value)
    return _value(schema, mt, v)


class RosBuilder:
    """Build rosbags objects of the generated types from asn1tools values (every field filled,
    as CDR needs: absent options and unchosen alternatives get zero values)."""

    def __init__(self, typestore, asn1_dir: Path) -> None:
        self.ts = typestore
        self.defs = definitions(Path(asn1_dir))
        self.schema = _schema(Path(asn1_dir))
        register(typestore, Path(asn1_dir))

    def _fields(self, name: str) -> list[tuple[str, str]]:
        return [tuple(line.split(" ", 1)) for line in self.defs[f"{PACKAGE}/msg/{name}"].splitlines()]  # type: ignore[misc]

    def _zero(self, typ: str):
        import numpy as np

        if typ.endswith("[]"):
            return np.zeros(0, dtype=np.uint8) if typ == "uint8[]" else []
        if "/" in typ:
            return self.default(typ.split("/")[-1])
        return False if typ == "bool" else "" if typ == "string" else 0

    def default(self, name: str):
        cls = self.ts.types[f"{PACKAGE}/msg/{name}"]
        return cls(**{f: self._zero(t) for t, f in self._fields(name)})

    def build(self, name: str, value):
        """asn1tools value of type ``name`` -> rosbags object."""
        import numpy as np

        t = self.schema.types[name]
        kind = t["type"]
        obj = self.default(name)
        if kind in ("INTEGER", "ENUMERATED", "BOOLEAN") or kind in ("IA5String", "UTF8String"):
            obj.value = value
        elif kind == "BIT STRING":
            data, nbits = value
            obj.value, obj.bits_unused = np.frombuffer(bytes(data), dtype=np.uint8).copy(), len(data) * 8 - nbits
        elif kind == "OCTET STRING":
            obj.value = np.frombuffer(bytes(value), dtype=np.uint8).copy()
        elif kind == "SEQUENCE OF":
            obj.array = [self.build(t["element"]["type"], v) for v in value]
        elif kind == "CHOICE":
            members = [m for m in t["members"] if m is not None]
            idx = [m["name"] for m in members].index(value[0])
            obj.choice = idx
            setattr(obj, snake(value[0]), self._member(members[idx], value[1]))
        elif kind == "SEQUENCE":
            for m in (m for m in t["members"] if m is not None):
                fname = snake(m["name"])
                if m["name"] not in value:
                    continue
                if m.get("optional") or "default" in m:
                    setattr(obj, f"{fname}_is_present", True)
                if m["type"].endswith(".&Type"):
                    c = CONTAINERS[value["containerId"] - 1]
                    setattr(obj, f"{fname}_{snake(c)}", self.build(c, value[m["name"]]))
                else:
                    setattr(obj, fname, self._member(m, value[m["name"]]))
        else:
            obj.value = self.build(kind, value)
        return obj

    def _member(self, m: dict, v):
        mt = m["type"]
        if mt in ("INTEGER", "BOOLEAN"):
            return v
        if mt.endswith(".&id"):
            return self.build("CpmContainerId", v)
        return self.build(mt, v)
