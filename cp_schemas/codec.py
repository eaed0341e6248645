"""The codec: the one place where wire bytes become models and back.

JSON (UTF-8) on the wire: readable in logs, the encoding Foxglove reads from MCAP, and
fast enough (pydantic-core parses and validates in one pass in Rust). Every failure is
turned into a ``Rejected`` with a short machine-countable ``reason`` and the ``field``
it concerns, so receivers can count and report bad input without crashing.

Parsing is strict (pydantic strict mode): ``"x": true`` is not the number 1.0 and
``"station_id": "1"`` is not the integer 1. JSON objects with a key given twice are
rejected too (``duplicate_key``): two receivers must never read one message differently.
"""

from __future__ import annotations

import json
import re
import threading
from collections import Counter
from dataclasses import dataclass
from typing import TypeVar

import pydantic_core
from pydantic import ValidationError

from . import keys, models
from .errors import RejectedInput

M = TypeVar("M", bound=models.Strict)

MAX_PAYLOAD_BYTES = {
    models.CPM: 256 * 1024,
    models.AgentView: 256 * 1024,
    models.Clock: 4 * 1024,
}
DEFAULT_MAX_PAYLOAD = 64 * 1024 * 1024
"""Grids and ground truth may be large; everything else is bounded well below."""


class Rejected(RejectedInput):
    """A payload that is not a valid message. ``reason`` is a short stable label."""

    def __init__(self, reason: str, field: str = "", detail: str = "") -> None:
        self.reason = reason
        self.field = field
        self.detail = detail
        where = f" at {field}" if field else ""
        super().__init__(f"{reason}{where}: {detail}" if detail else f"{reason}{where}")

    @property
    def label(self) -> str:
        """Counter label: reason plus field, e.g. ``out_of_range:objects.3.x``."""
        return f"{self.reason}:{self.field}" if self.field else self.reason


def encode(msg: models.Strict) -> bytes:
    return msg.model_dump_json().encode()


_ERROR_REASON = {
    "finite_number": "not_finite",
    "greater_than_equal": "out_of_range",
    "less_than_equal": "out_of_range",
    "greater_than": "out_of_range",
    "less_than": "out_of_range",
    "too_long": "too_long",
    "too_short": "too_short",
    "extra_forbidden": "unknown_field",
    "missing": "missing_field",
    "json_invalid": "malformed_json",
    "model_type": "wrong_type",
    "dict_type": "wrong_type",
    "list_type": "wrong_type",
    "int_type": "wrong_type",
    "float_type": "wrong_type",
    "string_type": "wrong_type",
    "int_parsing": "wrong_type",
    "float_parsing": "wrong_type",
    "bool_type": "wrong_type",
    "tuple_type": "wrong_type",
    "enum": "bad_enum",
    "literal_error": "bad_enum",
}


def from_validation_error(err: ValidationError) -> Rejected:
    """The ``Rejected`` (reason and field, e.g. ``not_finite:originating_vehicle.x``) of a
    pydantic validation error: the first error's location."""
    first = err.errors(include_url=False)[0]
    loc = ".".join(str(p) for p in first.get("loc", ()))
    typ = first.get("type", "invalid")
    msg = first.get("msg", "")
    if "protocol version" in msg:
        reason = "wrong_version"
    elif typ == "json_invalid":
        reason = "truncated_json" if "EOF" in msg else "malformed_json"
    else:
        reason = _ERROR_REASON.get(typ, "invalid")
    return Rejected(reason, loc, msg[:200])


def decode(model: type[M], payload: bytes | bytearray | memoryview) -> M:
    """Validate ``payload`` as ``model``; raise ``Rejected`` on anything wrong."""
    limit = MAX_PAYLOAD_BYTES.get(model, DEFAULT_MAX_PAYLOAD)
    if len(payload) > limit:
        raise Rejected("too_large", "", f"{len(payload)} bytes > {limit}")
    if len(payload) == 0:
        raise Rejected("empty", "")
    data = bytes(payload)
    try:
        msg = model.model_validate_json(data, strict=True)
    except ValidationError as err:
        raise from_validation_error(err) from None
    except (ValueError, UnicodeDecodeError, RecursionError) as err:
        raise Rejected("malformed_json", "", str(err)[:200]) from None
    reject_duplicate_keys(data)
    return msg


class _DuplicateKey(Exception):
    pass


def no_duplicates(pairs: list[tuple[str, object]]) -> dict[str, object]:
    out = dict(pairs)
    if len(out) != len(pairs):
        seen: set[str] = set()
        for k, _ in pairs:
            if k in seen:
                raise _DuplicateKey(k)
            seen.add(k)
    return out


def _no_duplicates_fast(data: bytes) -> bool:
    """True when no JSON object of ``data`` repeats a key, decided at C speed: parsing keeps one
    of repeated keys (and drops the other's value), so the parsed value written back out has
    fewer colons than the text exactly when a key was repeated (colons in strings count on
    both sides alike when the text has no escapes; nothing else in JSON holds one). False: a
    key repeats, or undecided (an escape such as ``\\u003a`` could write a colon)."""
    if b"\\" in data:
        return False
    try:
        parsed = pydantic_core.to_json(pydantic_core.from_json(data))
    except ValueError:
        return False
    return parsed.count(b":") == data.count(b":")


def reject_duplicate_keys(data: bytes) -> None:
    """Raise ``Rejected('duplicate_key', key)`` if any JSON object names a key twice.

    pydantic-core keeps the last of repeated keys; another parser may keep the first, so a
    message with both would mean two things. Called only on payloads that already
    validated (their nesting depth is bounded by the schema), one linear pass. Messages
    are cleared by colon counts (``_no_duplicates_fast``, about half the time of the exact pass);
    any they do not clear go through the exact pass, which names the key."""
    if _no_duplicates_fast(data):
        return
    try:
        json.loads(data, object_pairs_hook=no_duplicates)
    except _DuplicateKey as dup:
        raise Rejected("duplicate_key", str(dup.args[0])[:64]) from None
    except (ValueError, RecursionError) as err:  # valid for pydantic, not for json: still refuse
        raise Rejected("malformed_json", "", str(err)[:200]) from None


_STAMP_HINT = re.compile(rb'^\{"header":\{[^{}]{0,200}?"generation_time_ns":(\d{1,20})[,}]')


def stamp_hint(payload: bytes) -> int | None:
    """The generation stamp of a message as our encoder writes it (``{"header":{...
    "generation_time_ns":N``), read without parsing the rest; None when the payload does not
    start that way. A hint only: a payload it reads may still be invalid, so it may only
    serve to refuse a message early (the message is refused either way), never to accept one."""
    m = _STAMP_HINT.match(payload, 0, 256)
    return int(m.group(1)) if m else None


def decode_for_key(key: str, payload: bytes | bytearray | memoryview) -> models.Strict:
    try:
        model = keys.model_for_key(key)
    except keys.KeyError_ as err:
        raise Rejected("unknown_key", "", str(err)) from None
    return decode(model, payload)


@dataclass
class RejectCounter:
    """Thread-safe counts of rejected messages by reason label, plus the last few."""

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self.by_reason: Counter[str] = Counter()
        self.last: list[str] = []

    def add(self, rej: Rejected, key: str = "") -> None:
        with self._lock:
            self.by_reason[rej.label] += 1
            self.last.append(f"{key}: {rej}")
            del self.last[:-20]

    @property
    def total(self) -> int:
        return sum(self.by_reason.values())

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.by_reason)
