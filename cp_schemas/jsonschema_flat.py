"""JSON Schemas of the wire models in the subset Foxglove and Lichtblick read.

Their JSON-schema parser (``parseJsonSchema`` of their ``mcap-support`` package) walks
``properties`` and understands only: objects with ``properties``, arrays with one ``items``
schema whose type is a primitive or an object, primitive types (``boolean``, ``integer``,
``number``, ``string``, optionally ``contentEncoding: base64``; an ``enum`` beside the type is
fine) and integer enums written as ``oneOf`` of ``{const, title}``. pydantic emits ``$ref``/``$defs``, ``anyOf`` with ``null``
for optional fields, ``prefixItems`` for tuples and ``additionalProperties``-only objects for
dicts, so a channel with that schema does not open. ``foxglove_schema`` post-processes the
pydantic schema (the one source of truth) into that subset; ``problems`` lists what a schema
still has that the parser would reject, and is what the tests check over a real recording.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel

PRIMITIVES = ("boolean", "integer", "number", "string")


def foxglove_schema(model: type[BaseModel]) -> dict[str, Any]:
    """``model.model_json_schema()`` with every ``$ref`` inlined, optional fields as their
    non-null type, tuples of one type as arrays, and dicts as objects with (empty)
    ``properties``. Validation keywords (bounds, enums, patterns) are kept."""
    schema = model.model_json_schema()
    defs = schema.pop("$defs", {})
    out: dict[str, Any] = _flatten(schema, defs, ())
    if problems(out):
        raise ValueError(f"{model.__name__}: no Foxglove-readable JSON Schema: {problems(out)}")
    return out


def _flatten(node: Any, defs: dict[str, Any], seen: tuple[str, ...]) -> Any:
    if isinstance(node, list):
        return [_flatten(n, defs, seen) for n in node]
    if not isinstance(node, dict):
        return node
    node = dict(node)
    ref = node.pop("$ref", None)
    if ref is not None:
        name = ref.rsplit("/", 1)[-1]
        if name in seen:
            raise ValueError(f"recursive model {name} cannot be inlined")
        node = {**_flatten(defs[name], defs, (*seen, name)), **node}
    if "anyOf" in node:
        alternatives = [a for a in node.pop("anyOf") if a.get("type") != "null"]
        if len(alternatives) != 1:
            raise ValueError(f"union of {len(alternatives)} types cannot be flattened")
        if node.get("default", 0) is None:
            del node["default"]  # absent means None: the models leave such fields out when unset
        node = {**_flatten(alternatives[0], defs, seen), **node}
    if "prefixItems" in node:
        items = node.pop("prefixItems")
        if any(i != items[0] for i in items):
            raise ValueError("tuple of mixed types cannot be an array of one items schema")
        node.update(items=items[0], minItems=len(items), maxItems=len(items))
    if node.get("type") == "object" and "properties" not in node:
        node["properties"] = {}
    literal = ("required", "enum", "examples", "default", "const")
    out = {}
    for k, v in node.items():
        if k == "properties":
            out[k] = {name: _flatten(sub, defs, seen) for name, sub in v.items()}
        else:
            out[k] = v if k in literal else _flatten(v, defs, seen)
    return out


def problems(schema: dict[str, Any], path: str = "") -> list[str]:
    """What Foxglove's/Lichtblick's JSON-schema parser would reject in ``schema`` (a message
    schema: an object). Empty when the schema opens there."""
    if "$ref" in repr(schema):
        return [f"{path or '/'}: $ref"]
    if schema.get("type") != "object" or not isinstance(schema.get("properties"), dict):
        return [f'{path or "/"}: an object needs "type": "object" and "properties"']
    out: list[str] = []
    for name, field in schema["properties"].items():
        where = f"{path}/{name}"
        if "oneOf" in field:
            if not all(
                isinstance(a.get("const"), (int, float)) and not isinstance(a.get("const"), bool)
                for a in field["oneOf"]
            ):
                out.append(f"{where}: oneOf alternatives must be numeric consts")
            continue
        t = field.get("type")
        if t == "object":
            out += problems(field, where)
        elif t == "array":
            out += _item_problems(field.get("items"), where)
        elif t == "string":
            if field.get("contentEncoding") not in (None, "base64"):
                out.append(f"{where}: contentEncoding {field['contentEncoding']!r}")
        elif t not in PRIMITIVES:
            out.append(f"{where}: type {t!r}")
    return out


def _item_problems(items: Any, where: str) -> list[str]:
    if not isinstance(items, dict):
        return [f"{where}: an array needs one items schema"]
    t = items.get("type")
    if t == "object":
        return problems(items, f"{where}[]")
    if t == "string" and items.get("contentEncoding") is not None:
        return [f"{where}[]: contentEncoding in array items"]
    if t not in PRIMITIVES:
        return [f"{where}[]: array items of type {t!r}"]
    return []
