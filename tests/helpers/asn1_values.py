"""Hypothesis strategies for any value of an asn1tools UPER type, read from its compiled tree:
integers over their whole root range, every optional present or absent, every root CHOICE
alternative, lists over their SIZE range (capped, to keep examples small)."""

from __future__ import annotations

from typing import Any

from hypothesis import strategies as st


def _members(t: Any, cap: int) -> st.SearchStrategy[dict[str, Any]]:
    required = {m.name: value_of(m, cap) for m in t.root_members if not (m.optional or m.has_default())}
    optional = {m.name: value_of(m, cap) for m in t.root_members if m.optional or m.has_default()}
    return st.fixed_dictionaries(required, optional=optional)


def _bits(n: int) -> st.SearchStrategy[tuple[bytes, int]]:
    return st.integers(0, 2**n - 1).map(lambda v: ((v << (-n % 8)).to_bytes((n + 7) // 8, "big"), n))


def value_of(t: Any, cap: int = 3) -> st.SearchStrategy[Any]:
    kind = type(t).__name__
    if kind == "Integer":
        return st.integers(t.minimum, t.maximum)
    if kind == "Boolean":
        return st.booleans()
    if kind == "Null":
        return st.none()
    if kind == "Enumerated":
        return st.sampled_from(sorted(t.root_data_to_index))
    if kind == "Sequence":
        return _members(t, cap)
    if kind == "Choice":
        alts = [t.root_index_to_member[i] for i in range(len(t.root_index_to_member))]
        return st.one_of([st.tuples(st.just(m.name), value_of(m, cap)) for m in alts])
    if kind in ("SequenceOf", "SetOf"):
        return st.lists(value_of(t.element_type, cap), min_size=t.minimum, max_size=min(t.maximum, t.minimum + cap))
    if kind == "BitString":
        return st.integers(t.minimum, min(t.maximum, t.minimum + 16)).flatmap(_bits)
    if kind in ("OctetString", "OpenType"):
        return st.binary(max_size=40)
    raise NotImplementedError(kind)
