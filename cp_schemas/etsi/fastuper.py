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

from collections.abc import Callable
from typing import Any


class Slow(Exception):
    """This value or these bits are outside the fast path; ``reason`` says which construct."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class Bad(ValueError):
    """The fast decoder found the bits invalid (asn1tools is asked for the canonical error)."""


_SUPPORTED = {"Integer", "Sequence", "Choice", "SequenceOf", "SetOf", "Boolean", "Null", "Enumerated"}
_SUPPORTED |= {"OpenType", "OctetString", "BitString"}


def _kind(t: Any) -> str:
    return type(t).__name__


class _Writer:
    """Lines of generated source, fresh temporaries and constants shared by encoder and decoder."""

    def __init__(self, consts: dict[str, Any]) -> None:
        self.lines: list[str] = []
        self.n = 0
        self.consts = consts

    def tmp(self, stem: str = "t") -> str:
        self.n += 1
        return f"{stem}{self.n}"

    def const(self, value: Any) -> str:
        name = f"K{len(self.consts)}"
        self.consts[name] = value
        return name

    def emit(self, ind: int, line: str) -> None:
        self.lines.append("    " * ind + line)


def _where(t: Any) -> str:
    return f"{_kind(t)} {t.name}" if t.name else _kind(t)


# --- decoder ----------------------------------------------------------------------------------


class _Dec(_Writer):
    """Emits decoding statements; ``off`` is the bit offset from ``p`` known at compile time.

    Fixed-offset reads between two moves of ``p`` (an *epoch*) share one window: the run of
    bits is parsed once (``w = int(s[p + a:p + b], 2)``) and each field is a shift and mask.
    """

    def __init__(self, consts: dict[str, Any]) -> None:
        super().__init__(consts)
        self.epoch: tuple[int, int, list[tuple[str, int, int]]] | None = None
        self.resolved: dict[str, str] = {}

    @staticmethod
    def at(off: int) -> str:
        return f"p + {off}" if off else "p"

    def emit(self, ind: int, line: str) -> None:
        if self.epoch is not None and (line.endswith(":") or line.startswith("p +=") or ind != self.epoch[1]):
            self.close()
        super().emit(ind, line)

    def read(self, ind: int, off: int, nb: int) -> str:
        """An int expression for ``nb`` bits at ``p + off`` (resolved when the epoch closes)."""
        if self.epoch is None or self.epoch[1] != ind:
            self.close()
            self.epoch = (len(self.lines), ind, [])
        token = f"\x00{len(self.resolved) + len(self.epoch[2])}_{self.n}\x00"
        self.n += 1
        self.epoch[2].append((token, off, nb))
        return token

    def close(self) -> None:
        if self.epoch is None:
            return
        start, ind, reads = self.epoch
        self.epoch = None
        a, b = min(r[1] for r in reads), max(r[1] + r[2] for r in reads)
        if len(reads) == 1:
            (token, off, nb) = reads[0]
            self.resolved[token] = f"int(s[{self.at(off)}:{self.at(off + nb)}], 2)"
            return
        w = self.tmp("w")
        self.lines.insert(start, "    " * ind + f"{w} = int(s[{self.at(a)}:{self.at(b)}], 2)")
        for token, off, nb in reads:
            sh, mask = b - off - nb, (1 << nb) - 1
            expr = f"{w} >> {sh}" if sh else w
            self.resolved[token] = f"({expr})" if off == a else f"({expr} & {mask:#x})"

    def source(self) -> list[str]:
        self.close()
        out = []
        for line in self.lines:
            while "\x00" in line:
                i = line.index("\x00")
                j = line.index("\x00", i + 1)
                line = line[:i] + self.resolved[line[i : j + 1]] + line[j + 1 :]
            out.append(line)
        return out

    def flush(self, ind: int, off: int) -> int:
        if off:
            self.emit(ind, f"p += {off}")
        return 0

    def ext_bit(self, t: Any, ind: int, off: int) -> int:
        self.emit(ind, f"if {self.read(ind, off, 1)}: raise Slow('extension: {_where(t)}')")
        return off + 1

    def uint(self, ind: int, off: int, nb: int, plus: int = 0) -> tuple[str, int]:
        v = self.tmp()
        if nb == 0:
            self.emit(ind, f"{v} = {plus}")
        else:
            add = f" + {plus}" if plus > 0 else (f" - {-plus}" if plus < 0 else "")
            self.emit(ind, f"{v} = {self.read(ind, off, nb)}{add}")
        return v, off + nb

    def gen(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        kind = _kind(t)
        method: Callable[[Any, int, int], tuple[str, int]] | None = getattr(self, f"g_{kind}", None)
        if kind not in _SUPPORTED or method is None:
            self.emit(ind, f"raise Slow('unsupported: {_where(t)}')")
            return "None", off
        return method(t, ind, off)

    def g_Integer(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        if t.number_of_bits is None:
            self.emit(ind, f"raise Slow('unconstrained: {_where(t)}')")
            return "None", off
        if t.has_extension_marker:
            off = self.ext_bit(t, ind, off)
        v, off = self.uint(ind, off, t.number_of_bits, t.minimum)
        if not t.has_extension_marker and t.maximum < t.minimum + 2**t.number_of_bits - 1:
            self.emit(ind, f"if {v} > {t.maximum}: raise Bad('{_where(t)} > {t.maximum}')")
        return v, off

    def g_Boolean(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        v = self.tmp()
        self.emit(ind, f"{v} = {self.read(ind, off, 1)} == 1")
        return v, off + 1

    def g_Null(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        return "None", off

    def g_Enumerated(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        if t.additions_index_to_data is not None:
            off = self.ext_bit(t, ind, off)
        table = self.const(tuple(t.root_index_to_data[i] for i in range(len(t.root_index_to_data))))
        i, off = self.uint(ind, off, t.root_number_of_bits)
        self.emit(ind, f"{i} = {table}[{i}]")
        return i, off

    def g_Sequence(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        if t.additions is not None:
            off = self.ext_bit(t, ind, off)
        flags, k = {}, len(t.optionals)
        if k == 1:
            f = self.tmp("f")
            self.emit(ind, f"{f} = {self.read(ind, off, 1)}")
            flags[t.optionals[0].name] = f
        elif k > 1:
            f = self.tmp("f")
            self.emit(ind, f"{f} = {self.read(ind, off, k)}")
            flags = {m.name: f"{f} & {1 << (k - 1 - j)}" for j, m in enumerate(t.optionals)}
        off += k
        r, made, pending = self.tmp("r"), False, []
        for m in t.root_members:
            if m.name not in flags:
                v, off = self.gen(m, ind, off)
                if made:
                    self.emit(ind, f"{r}[{m.name!r}] = {v}")
                else:
                    pending.append(f"{m.name!r}: {v}")
                continue
            if not made:
                self.emit(ind, f"{r} = {{{', '.join(pending)}}}")
                made = True
            off = self.flush(ind, off)
            self.emit(ind, f"if {flags[m.name]}:")
            v, o = self.gen(m, ind + 1, 0)
            self.flush(ind + 1, o)
            self.emit(ind + 1, f"{r}[{m.name!r}] = {v}")
            if m.has_default():
                self.emit(ind, "else:")
                self.emit(ind + 1, f"{r}[{m.name!r}] = {self.const(m.default)}")
        if not made:
            self.emit(ind, f"{r} = {{{', '.join(pending)}}}")
        return r, off

    g_Set = None  # SET members are sorted by tag in asn1tools: left to asn1tools (Slow)

    def g_Choice(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        if t.number_of_indefinite_bits is not None:
            self.emit(ind, f"raise Slow('huge choice: {_where(t)}')")
            return "None", off
        if t.additions_index_to_member is not None:
            off = self.ext_bit(t, ind, off)
        members = [t.root_index_to_member[i] for i in range(len(t.root_index_to_member))]
        r = self.tmp("c")
        if len(members) == 1:
            v, off = self.gen(members[0], ind, off)
            self.emit(ind, f"{r} = ({members[0].name!r}, {v})")
            return r, off
        i, off = self.uint(ind, off, t.root_number_of_bits)
        for k, m in enumerate(members):  # every alternative starts at the same offset, and moves p itself
            self.emit(ind, f"{'if' if k == 0 else 'elif'} {i} == {k}:")
            v, o = self.gen(m, ind + 1, off)
            self.flush(ind + 1, o)
            self.emit(ind + 1, f"{r} = ({m.name!r}, {v})")
        self.emit(ind, f"else: raise Bad('choice index of {_where(t)}')")
        return r, 0

    def size(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        """The element/octet/bit count of a SIZE-constrained type (Slow if unbounded)."""
        if t.has_extension_marker:
            off = self.ext_bit(t, ind, off)
        if t.number_of_bits is None:
            self.emit(ind, f"raise Slow('unbounded size: {_where(t)}')")
            return "0", off
        n, off = self.uint(ind, off, t.number_of_bits if t.minimum != t.maximum else 0, t.minimum)
        if not t.has_extension_marker and t.maximum < t.minimum + 2**t.number_of_bits - 1:
            self.emit(ind, f"if {n} > {t.maximum}: raise Bad('size of {_where(t)} > {t.maximum}')")
        return n, off

    def g_SequenceOf(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        n, off = self.size(t, ind, off)
        off = self.flush(ind, off)
        lst = self.tmp("l")
        self.emit(ind, f"{lst} = []")
        self.emit(ind, f"for _ in range({n}):")
        v, o = self.gen(t.element_type, ind + 1, 0)
        self.flush(ind + 1, o)
        self.emit(ind + 1, f"{lst}.append({v})")
        return lst, 0

    g_SetOf = g_SequenceOf

    def octets(self, ind: int, n: str) -> str:
        v = self.tmp("b")
        self.emit(ind, f"{v} = int(s[p:p + 8 * {n}], 2).to_bytes({n}, 'big') if {n} else b''")
        self.emit(ind, f"p += 8 * {n}")
        return v

    def g_OctetString(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        n, off = self.size(t, ind, off)
        self.flush(ind, off)
        return self.octets(ind, n), 0

    def g_OpenType(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        n, off = self.uint(ind, off, 8)
        self.flush(ind, off)
        self.emit(ind, f"if {n} >= 128:")
        self.emit(ind + 1, f"if {n} >= 192: raise Slow('fragmented length: {_where(t)}')")
        self.emit(ind + 1, f"{n} = ({n} & 0x7F) << 8 | int(s[p:p + 8], 2)")
        self.emit(ind + 1, "p += 8")
        return self.octets(ind, n), 0

    def g_BitString(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        n, off = self.size(t, ind, off)
        self.flush(ind, off)
        v = self.tmp("b")
        self.emit(ind, f"{v} = ((int(s[p:p + {n}], 2) << (-{n} % 8)).to_bytes(({n} + 7) // 8, 'big') if {n} else b'')")
        self.emit(ind, f"p += {n}")
        return f"({v}, {n})", 0


# --- encoder ----------------------------------------------------------------------------------


class _Enc(_Writer):
    """Emits encoding statements into accumulator ``acc`` (an int) with bit count ``cnt``.

    ``k`` (returned and passed along) is the number of bits appended since ``cnt`` was last
    updated: fixed-width runs update ``cnt`` once.
    """

    def flush(self, ind: int, cnt: str, k: int) -> int:
        if k:
            self.emit(ind, f"{cnt} += {k}")
        return 0

    def put(self, ind: int, acc: str, value: str, nb: int) -> None:
        self.emit(ind, f"{acc} = {acc} << {nb} | {value}" if value != "0" else f"{acc} <<= {nb}")

    def gen(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        kind = _kind(t)
        method = getattr(self, f"e_{kind}", None)
        if kind not in _SUPPORTED or method is None:
            self.emit(ind, f"raise Slow('unsupported: {_where(t)}')")
            return k
        out: int = method(t, src, ind, acc, cnt, k)
        return out

    def uint(self, t: Any, value: str, ind: int, acc: str, nb: int, ext: bool) -> int:
        """Append ``value`` (already offset) in ``nb`` bits, after a 0 extension bit if ``ext``."""
        if nb == 0:
            self.emit(ind, f"if {value}: raise Slow('range: {_where(t)}')")
        else:
            self.emit(ind, f"if {value} >> {nb}: raise Slow('range: {_where(t)}')")
        if nb + ext:
            self.put(ind, acc, value if nb else "0", nb + ext)
        return nb + ext

    def e_Integer(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        if t.number_of_bits is None:
            self.emit(ind, f"raise Slow('unconstrained: {_where(t)}')")
            return k
        x = self.tmp("x")
        lo = t.minimum
        self.emit(ind, f"{x} = {src}" + (f" - {lo}" if lo > 0 else (f" + {-lo}" if lo < 0 else "")))
        return k + self.uint(t, x, ind, acc, t.number_of_bits, bool(t.has_extension_marker))

    def e_Boolean(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        self.put(ind, acc, f"(1 if {src} else 0)", 1)
        return k + 1

    def e_Null(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        return k

    def e_Enumerated(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        table = self.const(dict(t.root_data_to_index))
        i = self.tmp("x")
        self.emit(ind, f"{i} = {table}.get({src})")
        self.emit(ind, f"if {i} is None: raise Slow('enumeration value: {_where(t)}')")
        ext = t.additions_index_to_data is not None
        if t.root_number_of_bits + ext:
            self.put(ind, acc, i if t.root_number_of_bits else "0", t.root_number_of_bits + ext)
        return k + t.root_number_of_bits + ext

    def e_Sequence(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        d = self.tmp("d")
        self.emit(ind, f"{d} = {src}")
        if t.additions:  # additions known to the ASN.1: only the root is fast
            roots = self.const(frozenset(m.name for m in t.root_members))
            self.emit(ind, f"if not {roots}.issuperset({d}): raise Slow('extension: {_where(t)}')")
        head = [] if t.additions is None else ["0"]
        flags = {}
        for m in t.optionals:
            if m.has_default() and (m.optional or _kind(m) == "BitString"):
                self.emit(ind, f"raise Slow('default member: {_where(m)}')")
            if not m.optional:
                flags[m.name] = f = self.tmp("f")
                self.emit(ind, f"{f} = {m.name!r} in {d} and {d}[{m.name!r}] != {self.const(m.default)}")
                head.append(f"(1 if {f} else 0)")
            else:
                head.append(f"(1 if {m.name!r} in {d} else 0)")
        if head:
            terms = " | ".join(f"{h} << {len(head) - 1 - j}" for j, h in enumerate(head) if h != "0")
            self.put(ind, acc, f"({terms})" if terms else "0", len(head))
            k += len(head)
        for m in t.root_members:
            item = f"{d}[{m.name!r}]"
            if m.optional or m.has_default():
                k = self.flush(ind, cnt, k)
                self.emit(ind, f"if {flags[m.name]}:" if m.name in flags else f"if {m.name!r} in {d}:")
                self.flush(ind + 1, cnt, self.gen(m, item, ind + 1, acc, cnt, 0))
            else:
                k = self.gen(m, item, ind, acc, cnt, k)
        return k

    def e_Choice(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        if t.number_of_indefinite_bits is not None:
            self.emit(ind, f"raise Slow('huge choice: {_where(t)}')")
            return k
        c = self.tmp("c")
        self.emit(ind, f"{c} = {src}")
        ext = t.additions_index_to_member is not None
        nb = t.root_number_of_bits if len(t.root_index_to_member) > 1 else 0
        k = self.flush(ind, cnt, k)
        for i in range(len(t.root_index_to_member)):
            m = t.root_index_to_member[i]
            self.emit(ind, f"{'if' if i == 0 else 'elif'} {c}[0] == {m.name!r}:")
            if nb + ext:
                self.put(ind + 1, acc, str(i) if nb and i else "0", nb + ext)
            self.flush(ind + 1, cnt, self.gen(m, f"{c}[1]", ind + 1, acc, cnt, nb + ext))
        self.emit(ind, f"else: raise Slow('choice alternative: {_where(t)}')")
        return k

    def size(self, t: Any, n: str, ind: int, acc: str) -> int:
        if t.number_of_bits is None:
            self.emit(ind, f"raise Slow('unbounded size: {_where(t)}')")
            return 0
        self.emit(ind, f"if not {t.minimum} <= {n} <= {t.maximum}: raise Slow('size: {_where(t)}')")
        nb = t.number_of_bits if t.minimum != t.maximum else 0
        ext = bool(t.has_extension_marker)
        if nb + ext:
            self.put(ind, acc, f"({n} - {t.minimum})" if nb else "0", nb + ext)
        return nb + ext

    def e_SequenceOf(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        lst, n, el, a2, c2 = self.tmp("l"), self.tmp("n"), self.tmp("el"), self.tmp("a"), self.tmp("m")
        self.emit(ind, f"{lst} = {src}")
        self.emit(ind, f"{n} = len({lst})")
        k = self.flush(ind, cnt, k + self.size(t, n, ind, acc))
        self.emit(ind, f"for {el} in {lst}:")
        self.emit(ind + 1, f"{a2} = 0")
        self.emit(ind + 1, f"{c2} = 0")
        kk = self.gen(t.element_type, el, ind + 1, a2, c2, 0)
        self.flush(ind + 1, c2, kk)
        self.emit(ind + 1, f"{acc} = {acc} << {c2} | {a2}")
        self.emit(ind + 1, f"{cnt} += {c2}")
        return k

    e_SetOf = e_SequenceOf

    def octets(self, b: str, n: str, ind: int, acc: str, cnt: str) -> None:
        self.emit(ind, f"{acc} = {acc} << 8 * {n} | int.from_bytes({b}, 'big')")
        self.emit(ind, f"{cnt} += 8 * {n}")

    def e_OctetString(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        b, n = self.tmp("b"), self.tmp("n")
        self.emit(ind, f"{b} = {src}")
        self.emit(ind, f"{n} = len({b})")
        k = self.flush(ind, cnt, k + self.size(t, n, ind, acc))
        self.octets(b, n, ind, acc, cnt)
        return k

    def e_OpenType(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        b, n = self.tmp("b"), self.tmp("n")
        self.emit(ind, f"{b} = {src}")
        self.emit(ind, f"{n} = len({b})")
        k = self.flush(ind, cnt, k)
        self.emit(ind, f"if {n} < 128:")
        self.emit(ind + 1, f"{acc} = {acc} << 8 | {n}")
        self.emit(ind + 1, f"{cnt} += 8")
        self.emit(ind, f"elif {n} < 16384:")
        self.emit(ind + 1, f"{acc} = {acc} << 16 | 0x8000 | {n}")
        self.emit(ind + 1, f"{cnt} += 16")
        self.emit(ind, f"else: raise Slow('fragmented length: {_where(t)}')")
        self.octets(b, n, ind, acc, cnt)
        return k

    def e_BitString(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        b, n = self.tmp("b"), self.tmp("n")
        self.emit(ind, f"{b}, {n} = {src}")
        if t.has_named_bits:  # asn1tools' own trailing-zero rule (X.691 16.2 for named bits)
            self.emit(ind, f"if not {t.minimum} <= {n} <= {t.maximum}: raise Slow('size: {_where(t)}')")
            self.emit(ind, f"{b}, {n} = {self.const(t.rstrip_zeros)}({b}, {n})")
        k = self.flush(ind, cnt, k + self.size(t, n, ind, acc))
        self.emit(ind, f"if {n}:")
        self.emit(ind + 1, f"{acc} = {acc} << {n} | int.from_bytes({b}, 'big') >> (8 * len({b}) - {n})")
        self.emit(ind + 1, f"{cnt} += {n}")
        return k


# --- the codec --------------------------------------------------------------------------------


def _source(name: str, root: Any, consts: dict[str, Any]) -> str:
    dec = _Dec(consts)
    v, off = dec.gen(root, 1, 0)
    dec.flush(1, off)
    dec_lines = dec.source()
    enc = _Enc(consts)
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
        consts: dict[str, Any] = {}
        parts = []
        self.names = {}
        for i, name in enumerate(type_names):
            parts.append(_source(f"t{i}", compiled.types[name]._type, consts))
            self.names[name] = f"t{i}"
        self.source = "\n".join(parts)
        scope: dict[str, Any] = {"Slow": Slow, "Bad": Bad, **consts}
        exec(compile(self.source, "<cp_schemas.etsi.fastuper generated>", "exec"), scope)
        self._enc = {n: scope[f"encode_{f}"] for n, f in self.names.items()}
        self._dec = {n: scope[f"decode_{f}"] for n, f in self.names.items()}

    def encode(self, name: str, value: Any) -> bytes:
        out: bytes = self._enc[name](value)
        return out

    def decode(self, name: str, data: bytes) -> Any:
        return self._dec[name](data)
