"""JSON Schemas of Foxglove's well-known types, derived from the schemas foxglove-sdk ships.

foxglove-sdk (a dependency, for the live view) carries every well-known type as a protobuf
FileDescriptorSet (``foxglove.messages.Grid.get_schema()``). For MCAP files with JSON
messages Foxglove wants the same type as a JSON Schema under the same name, with the JSON
conventions Foxglove uses: times as ``{sec, nsec}``, bytes as base64 strings, enums as
integers. This module turns the shipped descriptor into that JSON Schema, so the schema in
our logs always matches the installed SDK's definition and nothing is copied by hand.
"""

from __future__ import annotations

import json
from functools import cache

from google.protobuf import descriptor_pb2

_F = descriptor_pb2.FieldDescriptorProto

_SCALARS: dict[int, dict[str, object]] = {
    _F.TYPE_DOUBLE: {"type": "number"},
    _F.TYPE_FLOAT: {"type": "number"},
    _F.TYPE_INT64: {"type": "integer"},
    _F.TYPE_UINT64: {"type": "integer", "minimum": 0},
    _F.TYPE_INT32: {"type": "integer"},
    _F.TYPE_FIXED64: {"type": "integer", "minimum": 0},
    _F.TYPE_FIXED32: {"type": "integer", "minimum": 0},
    _F.TYPE_BOOL: {"type": "boolean"},
    _F.TYPE_STRING: {"type": "string"},
    _F.TYPE_BYTES: {"type": "string", "contentEncoding": "base64"},
    _F.TYPE_UINT32: {"type": "integer", "minimum": 0},
    _F.TYPE_SFIXED32: {"type": "integer"},
    _F.TYPE_SFIXED64: {"type": "integer"},
    _F.TYPE_SINT32: {"type": "integer"},
    _F.TYPE_SINT64: {"type": "integer"},
}

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
    "required": ["sec", "nsec"],
}
_DURATION = {
    "type": "object",
    "title": "duration",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
    "required": ["sec", "nsec"],
}


def _descriptor_set(type_name: str) -> descriptor_pb2.FileDescriptorSet:
    import foxglove.messages as fm

    short = type_name.removeprefix("foxglove.")
    cls = getattr(fm, short, None)
    if cls is None:
        raise KeyError(f"foxglove-sdk has no well-known type {type_name!r}")
    schema = cls.get_schema()
    if schema.encoding != "protobuf":
        raise ValueError(f"unexpected schema encoding {schema.encoding!r} for {type_name}")
    fds = descriptor_pb2.FileDescriptorSet()
    fds.ParseFromString(bytes(schema.data))
    return fds


@cache
def json_schema(type_name: str) -> dict:
    """The JSON Schema of a Foxglove well-known type, e.g. ``json_schema("foxglove.Grid")``."""
    fds = _descriptor_set(type_name)
    messages: dict[str, descriptor_pb2.DescriptorProto] = {}
    enums: dict[str, descriptor_pb2.EnumDescriptorProto] = {}
    for f in fds.file:
        pkg = f".{f.package}" if f.package else ""
        for m in f.message_type:
            messages[f"{pkg}.{m.name}"] = m
            for e in m.enum_type:
                enums[f"{pkg}.{m.name}.{e.name}"] = e
        for e in f.enum_type:
            enums[f"{pkg}.{e.name}"] = e

    def message(full: str) -> dict:
        if full == ".google.protobuf.Timestamp":
            return dict(_TIME)
        if full == ".google.protobuf.Duration":
            return dict(_DURATION)
        m = messages[full]
        props = {fld.name: field(fld) for fld in m.field}
        # Foxglove's own JSON Schemas list every field as required: so do we
        return {"title": full.lstrip("."), "type": "object", "properties": props, "required": list(props)}

    def field(fld: descriptor_pb2.FieldDescriptorProto) -> dict:
        if fld.type == _F.TYPE_MESSAGE:
            item = message(fld.type_name)
        elif fld.type == _F.TYPE_ENUM:
            e = enums[fld.type_name]
            item = {
                "title": fld.type_name.lstrip("."),
                "oneOf": [{"title": v.name, "const": v.number} for v in e.value],
            }
        else:
            item = dict(_SCALARS[fld.type])
        if fld.label == _F.LABEL_REPEATED:
            return {"type": "array", "items": item}
        return item

    out = message(f".{type_name}")
    out["$comment"] = "Derived from the protobuf schema shipped with foxglove-sdk"
    return out


def json_schema_bytes(type_name: str) -> bytes:
    return json.dumps(json_schema(type_name), sort_keys=True).encode()
