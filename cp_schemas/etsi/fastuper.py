"""A fast UPER codec generated from asn1tools' compiled type tree (the user's ASN.1, not constants).

asn1tools interprets its type tree one method call per bit field; for a 30-object CPM that is
thousands of calls per message. ``FastUper`` walks the same tree once, at compile time, and
writes one straight-line Python function per top-level type (encoder and decoder), with the
field widths, offsets, ranges, presence bitmaps and choice indexes of *that* tree inlined:

* decode: the octets become one string of ``'0'``/``'1'``; each field is ``int(s[i:j], 2)`` at
  an offset known at compile time relative to the last variable-length item;
* encode: fields are shifted into a Python int (one small int per list element, joined once).

Values are asn1tools' own representation (dicts, ``(alternative, value)`` tuples, lists, bytes),
so the fast codec is a drop-in for ``compiled.encode/decode`` and is checked against it
byte-for-byte (tests/test_etsi_fastuper.py).

Shapes the generator does not cover raise ``Slow(reason)`` at run time, only for the messages
that carry them: extension additions present (a SEQUENCE/CHOICE/INTEGER/SIZE extension bit
set), unconstrained or semi-constrained integers, unbounded sizes and fragmented lengths,
character strings, REAL, recursive types. ``Slow`` and any other error mean "let asn1tools
do it": the caller (``cp_schemas.etsi.codec.EtsiCodec``) then encodes/decodes with asn1tools
and counts the message by reason, so the result (value, bytes, or the rejection) is always
asn1tools' own. The fast decoder applies the same constraint checks as asn1tools'
``check_constraints=True`` (ranges and sizes without an extension marker), so it never
accepts what asn1tools would reject.
"""

from __future__ import annotations

from typing import Any

from .fastuper_enc import EncoderWriter
from .fastuper_gen import Bad, DecoderWriter, Slow

__all__ = ["Bad", "FastUper", "Slow"]


# --- the codec --------------------------------------------------------------------------------


def _source(name: str, root: Any, consts: dict[str, Any]) -> str:
    dec = DecoderWriter(consts)
    v, off = dec.gen(root, 1, 0)
    dec.flush(1, off)
    dec_lines = dec.source()
    enc = EncoderWriter(consts)
    k = enc.gen(root, "value", 1, "acc", "cnt", 0)
    enc.flush(1, "cnt", k)
    return "\n".join(
        [
            f"def decode_{name}(data):",
            "    s = bin(int.from_bytes(data, 'big') | 1 << 8 * len(data))[3:]",
            "    p = 0",
            *dec_lines,
            "    if p > len(s): raise Bad('out of data')",
            f"    return {v}",
            "",
            f"def encode_{name}(value):",
            "    acc = 0",
            "    cnt = 0",
            *enc.lines,
            "    pad = -cnt % 8",
            "    return (acc << pad).to_bytes((cnt + pad) // 8, 'big')",
            "",
        ]
    )


class FastUper:
    """Generated encoders/decoders for ``type_names`` of an asn1tools UPER specification.

    ``encode(name, value)`` / ``decode(name, data)`` behave as asn1tools' (``check_types=False``
    and ``check_constraints=True`` respectively) or raise: ``Slow`` outside the fast path,
    anything else for bits the fast decoder finds invalid. Both mean "ask asn1tools".
    """

    def __init__(self, compiled: Any, type_names: list[str] | tuple[str, ...]) -> None:
        self._enc: dict[str, Any] = {}
        self._dec: dict[str, Any] = {}
        self.unavailable: dict[str, str] = {}  # type name -> why no code could be generated
        sources = []
        for i, name in enumerate(type_names):
            consts: dict[str, Any] = {}
            try:  # one type per compile: a construct the generator or Python's compiler cannot take
                text = _source(f"t{i}", compiled.types[name]._type, consts)  # costs that type alone
                scope: dict[str, Any] = {"Slow": Slow, "Bad": Bad, **consts}
                exec(compile(text, f"<cp_schemas.etsi.fastuper generated: {name}>", "exec"), scope)
            except Exception as e:
                self.unavailable[name] = f"no fast code for {name}: {type(e).__name__}: {str(e)[:80]}"
                continue
            sources.append(text)
            self._enc[name], self._dec[name] = scope[f"encode_t{i}"], scope[f"decode_t{i}"]
        self.source = "\n".join(sources)

    def _missing(self, name: str) -> Slow:
        return Slow(self.unavailable.get(name, f"no fast code for {name}"))

    def encode(self, name: str, value: Any) -> bytes:
        fn = self._enc.get(name)
        if fn is None:
            raise self._missing(name)
        out: bytes = fn(value)
        return out

    def decode(self, name: str, data: bytes) -> Any:
        fn = self._dec.get(name)
        if fn is None:
            raise self._missing(name)
        return fn(data)
