"""The perceived object container as columns: project objects <-> UPER bits, no per-object dicts.

The CPMs the project sends have one shape: every ``PerceivedObject`` carries the same
members (objectId, measurementDeltaTime, x/y position, cartesian velocity, zAngle, length,
width, perception quality, one classification entry). In that shape every object is a
fixed-width run of bits followed by its classification, and each field sits at a fixed offset
in the run. ``Layout`` walks asn1tools' compiled type tree once with that shape (the widths,
ranges, presence bits and choice indexes come from the user's ASN.1, as in ``fastuper``) and
records where each field goes. Encoding then packs whole numpy columns into 64-bit words and
joins one Python int per object; decoding cuts the words out of the bit string and checks
every constant bit (presence, choice index, extension bits) and every range constraint the
generic decoder checks.

A container outside that shape (other members, polar velocity, several classification
entries, an extension bit, a range violation) is declined (``None``) and goes through the
generic path (``fastuper`` dicts, then asn1tools), so the result is always the generic one:
tests/test_etsi_columns.py checks both byte for byte and value for value.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import models
from ..models import ObjectClass
from . import classes
from .convert import GeoContext, Reference, objects_from_rows

TAIL = "<tail>"
"""Template leaf: an opaque run that follows the fixed part (the classification, the objects)."""

FIELDS = (
    "object_id",
    "mdt",
    "px",
    "pxc",
    "py",
    "pyc",
    "ve",
    "vec",
    "vn",
    "vnc",
    "z",
    "zc",
    "w",
    "wc",
    "ln",
    "lnc",
    "q",
)

OBJECT_SHAPE: dict[str, Any] = {
    "objectId": "object_id",
    "measurementDeltaTime": "mdt",
    "position": {
        "xCoordinate": {"value": "px", "confidence": "pxc"},
        "yCoordinate": {"value": "py", "confidence": "pyc"},
    },
    "velocity": (
        "cartesianVelocity",
        {"xVelocity": {"value": "ve", "confidence": "vec"}, "yVelocity": {"value": "vn", "confidence": "vnc"}},
    ),
    "angles": {"zAngle": {"value": "z", "confidence": "zc"}},
    "objectDimensionY": {"value": "w", "confidence": "wc"},
    "objectDimensionX": {"value": "ln", "confidence": "lnc"},
    "objectPerceptionQuality": "q",
    "classification": TAIL,
}
CLASS_CONFIDENCE = 101  # ConfidenceLevel unavailable: the project has no class confidence


class NoLayout(ValueError):
    """The compiled ASN.1 has a construct this layout cannot take (the generic path is used)."""


@dataclass(frozen=True)
class Slot:
    """A field of ``width`` bits holding ``value - lo``; ``hi`` is the largest allowed value."""

    name: str
    lo: int
    hi: int
    width: int


Item = tuple[int, int] | Slot | str  # (constant, width), a field, or TAIL


def walk(t: Any, v: Any, out: list[Item]) -> None:
    """Append the UPER items of value template ``v`` of type ``t`` (mirrors ``fastuper_enc``)."""
    kind = type(t).__name__
    if isinstance(v, str) and v == TAIL:
        out.append(TAIL)
    elif kind == "Integer":
        if t.number_of_bits is None:
            raise NoLayout(f"unconstrained integer {t.name}")
        if t.has_extension_marker:
            out.append((0, 1))
        if isinstance(v, str):
            out.append(Slot(v, t.minimum, t.maximum, t.number_of_bits))
        elif t.minimum <= v <= t.maximum:
            out.append((v - t.minimum, t.number_of_bits))
        else:
            raise NoLayout(f"constant {v} outside {t.name}")
    elif kind == "Sequence":
        if t.additions is not None:
            out.append((0, 1))
        for m in t.optionals:
            if m.has_default():
                raise NoLayout(f"default member {m.name}")
            out.append((int(m.name in v), 1))
        for m in t.root_members:
            if m.name in v:
                walk(m, v[m.name], out)
            elif not m.optional:
                raise NoLayout(f"mandatory member {m.name} missing")
        if set(v) - {m.name for m in t.root_members}:
            raise NoLayout(f"members outside the root of {t.name}")
    elif kind == "Choice":
        names = [t.root_index_to_member[i].name for i in range(len(t.root_index_to_member))]
        ext = int(t.additions_index_to_member is not None)
        nb = t.root_number_of_bits if len(names) > 1 else 0
        i = names.index(v[0])
        out.append((i, nb + ext))
        walk(t.root_index_to_member[i], v[1], out)
    elif kind == "SequenceOf" and isinstance(v, list) and t.minimum <= len(v) <= t.maximum:
        nb = t.number_of_bits if t.minimum != t.maximum else 0
        out.append((len(v) - t.minimum, nb + int(bool(t.has_extension_marker))))
        for e in v:
            walk(t.element_type, e, out)
    elif kind == "Enumerated":
        ext = int(t.additions_index_to_data is not None)
        out.append((dict(t.root_data_to_index)[v], t.root_number_of_bits + ext))
    else:
        raise NoLayout(f"{kind} {getattr(t, 'name', '')}")


def _constant(items: list[Item]) -> tuple[int, int]:
    acc = n = 0
    for it in items:
        if not isinstance(it, tuple):
            raise NoLayout("a constant run holds a field")
        acc, n = acc << it[1] | it[0], n + it[1]
    return acc, n


class Bits:
    """A fixed run of items as per-bit tables: constant bits, and which field bit each other is."""

    def __init__(self, items: list[Item]) -> None:
        self.slots = [it for it in items if isinstance(it, Slot)]
        if any(sl.width > 52 for sl in self.slots):
            raise NoLayout("a field wider than 52 bits")
        slot_of: list[int] = []
        shift: list[int] = []
        const: list[int] = []
        for it in items:
            if isinstance(it, Slot):
                j = self.slots.index(it)
                slot_of += [j] * it.width
                shift += range(it.width - 1, -1, -1)
                const += [0] * it.width
            else:
                if not isinstance(it, tuple):
                    raise NoLayout("an opaque run inside a fixed part")
                c, w = it
                slot_of += [-1] * w
                shift += [0] * w
                const += [c >> (w - 1 - b) & 1 for b in range(w)]
        self.width = len(const)
        self.is_const = np.array(slot_of) < 0
        self.slot_of = np.maximum(np.array(slot_of, dtype=np.intp), 0)
        self.shift = np.array(shift, dtype=np.int64)[:, None]
        self.const = np.array(const, dtype=np.uint8)
        self.names = [sl.name for sl in self.slots]
        self.lo = np.array([sl.lo for sl in self.slots], dtype=np.int64)[:, None]
        self.span = np.array([sl.hi - sl.lo for sl in self.slots], dtype=np.int64)[:, None]
        weights = np.zeros((self.width, len(self.slots)))  # float: exact below 2**53, and BLAS-fast
        weights[~self.is_const, self.slot_of[~self.is_const]] = 2.0 ** self.shift[~self.is_const, 0]
        self.weights = weights
        self.const_at = np.flatnonzero(self.is_const)
        self.const_bits = self.const[self.is_const]

        # the same run as one Python int: constant bits under a mask, and each field's shift
        self.mask = int("".join("1" if c else "0" for c in self.is_const) or "0", 2)
        self.const_int = int("".join(str(b) for b in const) or "0", 2)
        ends = np.cumsum([it.width if isinstance(it, Slot) else it[1] for it in items])
        self.shifts = [self.width - int(e) for e, it in zip(ends, items, strict=True) if isinstance(it, Slot)]

    def one(self, values: dict[str, int]) -> int | None:
        """The run for one row of scalar values; None if a value is outside its field's range."""
        acc = self.const_int
        for sl, sh in zip(self.slots, self.shifts, strict=True):
            v = values[sl.name]
            if not sl.lo <= v <= sl.hi:
                return None
            acc |= v - sl.lo << sh
        return acc

    def one_back(self, run: int) -> dict[str, int] | None:
        """``one`` backwards; None if a constant bit or a range is violated."""
        if run & self.mask != self.const_int:
            return None
        out = {}
        for sl, sh in zip(self.slots, self.shifts, strict=True):
            out[sl.name] = v = (run >> sh & (1 << sl.width) - 1) + sl.lo
            if v > sl.hi:
                return None
        return out

    def bits(self, cols: dict[str, np.ndarray]) -> np.ndarray | None:
        """(rows x width) bits for these columns; None if a value is outside its field's range."""
        v = np.array([cols[n] for n in self.names], dtype=np.int64) - self.lo
        if np.any((v < 0) | (v > self.span)):
            return None
        b = (v[self.slot_of] >> self.shift & 1).astype(np.uint8)
        return np.where(self.is_const[:, None], self.const[:, None], b).T

    def values(self, b: np.ndarray) -> dict[str, np.ndarray] | None:
        """Columns for (rows x width) bits; None if a constant bit or a range is violated."""
        if np.any(b[:, self.const_at] != self.const_bits):
            return None
        v = (b @ self.weights).astype(np.int64)
        if np.any(self.span < v.T):
            return None
        v += self.lo[:, 0]
        return {n: v[:, j] for j, n in enumerate(self.names)}


def _bits_of(value: int, width: int) -> list[int]:
    return [value >> (width - 1 - b) & 1 for b in range(width)]


class Layout:
    """Where the project's object fields sit in ETSI's ``PerceivedObjectContainer`` (UPER)."""

    def __init__(self, head: list[Item], obj: list[Item], tails: dict[int, tuple[int, int]]) -> None:
        self.head, self.obj = Bits(head), Bits(obj)  # head: numberOfPerceivedObjects, list length
        self.tails = tails  # project class -> (classification bits, width)
        rows = sorted(tails)
        self._row = {c: i for i, c in enumerate(rows)}
        widest = max(w for _, w in tails.values())
        self._tail_bits = np.zeros((len(rows), widest), dtype=np.uint8)
        self._tail_mask = np.zeros((len(rows), widest), dtype=bool)
        self._back: dict[int, dict[int, int]] = {}  # width -> classification bits -> project class
        for i, c in enumerate(rows):
            v, w = tails[c]
            self._tail_bits[i, :w], self._tail_mask[i, :w] = _bits_of(v, w), True
            self._back.setdefault(w, {})[v] = c

    @classmethod
    def build(cls, compiled: Any, vehicle_set: frozenset[int] | None) -> Layout:
        container = compiled.types["PerceivedObjectContainer"]._type
        head: list[Item] = []
        walk(container, {"numberOfPerceivedObjects": "n", "perceivedObjects": TAIL}, head)
        if head[-1] != TAIL:
            raise NoLayout("the object list is not the container's last member")
        seq_of = next(m for m in container.root_members if m.name == "perceivedObjects")
        head[-1:] = [(0, 1)] if seq_of.has_extension_marker else []
        head.append(Slot("count", seq_of.minimum, seq_of.maximum, seq_of.number_of_bits))
        obj: list[Item] = []
        walk(seq_of.element_type, OBJECT_SHAPE, obj)
        if obj.count(TAIL) != 1 or obj[-1] != TAIL:
            raise NoLayout("classification is not the object's last member")
        description = next(m for m in seq_of.element_type.root_members if m.name == "classification")
        tails: dict[int, tuple[int, int]] = {}
        for c in ObjectClass:
            form = classes.to_etsi(c)
            try:
                if classes.from_etsi(form, vehicle_set) != c:
                    continue
            except ValueError:
                continue  # outside the specification's value set: the generic path judges it
            items: list[Item] = []
            walk(description, [{"objectClass": form, "confidence": CLASS_CONFIDENCE}], items)
            tails[int(c)] = _constant(items)
        return cls(head, obj[:-1], tails)

    def encode(self, cols: dict[str, np.ndarray], kinds: list[int], total: int) -> bytes | None:
        """UPER bytes of a ``PerceivedObjectContainer`` with these object columns; None: declined."""
        k = len(kinds)
        head = self.head.one({"n": min(255, total), "count": k})
        rows = [self._row.get(c, -1) for c in kinds]
        if head is None or -1 in rows:
            return None
        parts = [np.array(_bits_of(head, self.head.width), dtype=np.uint8)]
        if k:
            b = self.obj.bits(cols)
            if b is None:
                return None
            mask = np.ones((k, self.obj.width + self._tail_mask.shape[1]), dtype=bool)
            mask[:, self.obj.width :] = self._tail_mask[rows]
            parts.append(np.concatenate([b, self._tail_bits[rows]], axis=1)[mask])
        return np.packbits(np.concatenate(parts)).tobytes()

    def decode(self, data: bytes) -> tuple[dict[str, np.ndarray], list[int]] | None:
        """Object columns and classes of a ``PerceivedObjectContainer``; None: not this shape."""
        s = bin(int.from_bytes(data, "big") | 1 << 8 * len(data))[3:]
        bits = np.frombuffer(s.encode("ascii"), dtype=np.uint8) - 48
        hw, ow = self.head.width, self.obj.width
        head = self.head.one_back(int(s[:hw], 2)) if len(s) >= hw else None
        if head is None:
            return None
        k = head["count"]
        if not k:
            return {"n": np.array([head["n"]]), **{n: np.zeros(0, dtype=np.int64) for n in self.obj.names}}, []
        found = self._uniform(s, bits, k) or self._one_by_one(s, k)
        if found is None:
            return None
        starts, kinds = found
        cols = self.obj.values(bits[starts[:, None] + np.arange(ow)])
        if cols is None:
            return None
        cols["n"] = np.array([head["n"]])
        return cols, kinds

    def _uniform(self, s: str, bits: np.ndarray, k: int) -> tuple[np.ndarray, list[int]] | None:
        """Object starts and classes if every classification has the same width (all at once).

        Sound because the classification code is prefix-free: where every object's tail at the
        stride of one width is a codeword of that width, reading them one by one finds the same.
        """
        hw, ow = self.head.width, self.obj.width
        for tw, table in self._back.items():
            if hw + k * (ow + tw) > len(s):
                continue
            starts = hw + np.arange(k) * (ow + tw)
            tails = bits[(starts + ow)[:, None] + np.arange(tw)] @ (2.0 ** np.arange(tw - 1, -1, -1))
            kinds = [table.get(v) for v in tails.astype(np.int64).tolist()]
            if None not in kinds:
                return starts, kinds  # type: ignore[return-value]
        return None

    def _one_by_one(self, s: str, k: int) -> tuple[np.ndarray, list[int]] | None:
        """Object starts and classes, reading each classification to find the next object."""
        p = self.head.width
        starts: list[int] = []
        kinds: list[int] = []
        back = list(self._back.items())
        for _ in range(k):
            starts.append(p)
            p += self.obj.width
            for tw, table in back:
                c = table.get(int(s[p : p + tw] or "0", 2)) if p + tw <= len(s) else None
                if c is not None:
                    kinds.append(c)
                    p += tw
                    break
            else:
                return None
        return np.array(starts), kinds


def objects_from_columns(
    cols: dict[str, np.ndarray], kinds: list[int], ctx: GeoContext, ref: Reference
) -> tuple[list[models.PerceivedObject], dict[str, int]]:
    """``convert.objects_back`` for the columns ``Layout.decode`` gives (the same numbers, no dicts)."""
    px, py, ve, vn = cols["px"], cols["py"], cols["ve"], cols["vn"]
    keep = (px != -131072) & (px != 131071) & (py != -131072) & (py != 131071)
    n_out = len(px) - int(keep.sum())
    dropped = {"position_out_of_range": n_out} if n_out else {}
    if not keep.any():
        return [], dropped
    moving = (ve != 16383) & (vn != 16383)
    a = np.stack(
        [
            px / 100.0,
            py / 100.0,
            np.where(moving, ve / 100.0, 0.0),
            np.where(moving, vn / 100.0, 0.0),
            cols["z"],
            cols["pxc"],
            cols["pyc"],
            cols["ln"],
            cols["w"],
            cols["q"] / 15.0,
        ],
        axis=1,
    ).astype(float)
    ids, mdts = cols["object_id"], cols["mdt"]
    if n_out:
        a, ids, mdts, kinds = a[keep], ids[keep], mdts[keep], [kinds[i] for i in np.flatnonzero(keep).tolist()]
    return objects_from_rows(a, ids.tolist(), mdts.tolist(), [_CLASS[c] for c in kinds], ctx, ref, dropped)


_CLASS: dict[int, models.ObjectClass | str] = {int(c): c for c in ObjectClass}
