"""Code generation for ``cp_schemas.etsi.fastuper``: shared pieces and the decoder writer."""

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


SUPPORTED_TYPES = {"Integer", "Sequence", "Choice", "SequenceOf", "SetOf", "Boolean", "Null", "Enumerated"}
SUPPORTED_TYPES |= {"OpenType", "OctetString", "BitString"}


def type_kind(t: Any) -> str:
    return type(t).__name__


class SourceWriter:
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


def type_where(t: Any) -> str:
    return f"{type_kind(t)} {t.name}" if t.name else type_kind(t)


class DecoderWriter(SourceWriter):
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
        self.emit(ind, f"if {self.read(ind, off, 1)}: raise Slow('extension: {type_where(t)}')")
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
        kind = type_kind(t)
        method: Callable[[Any, int, int], tuple[str, int]] | None = getattr(self, f"g_{kind}", None)
        if kind not in SUPPORTED_TYPES or method is None:
            self.emit(ind, f"raise Slow('unsupported: {type_where(t)}')")
            return "None", off
        return method(t, ind, off)

    def g_Integer(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        if t.number_of_bits is None:
            self.emit(ind, f"raise Slow('unconstrained: {type_where(t)}')")
            return "None", off
        if t.has_extension_marker:
            off = self.ext_bit(t, ind, off)
        v, off = self.uint(ind, off, t.number_of_bits, t.minimum)
        if not t.has_extension_marker and t.maximum < t.minimum + 2**t.number_of_bits - 1:
            self.emit(ind, f"if {v} > {t.maximum}: raise Bad('{type_where(t)} > {t.maximum}')")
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
            self.emit(ind, f"raise Slow('huge choice: {type_where(t)}')")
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
        self.emit(ind, f"else: raise Bad('choice index of {type_where(t)}')")
        return r, 0

    def size(self, t: Any, ind: int, off: int) -> tuple[str, int]:
        """The element/octet/bit count of a SIZE-constrained type (Slow if unbounded)."""
        if t.has_extension_marker:
            off = self.ext_bit(t, ind, off)
        if t.number_of_bits is None:
            self.emit(ind, f"raise Slow('unbounded size: {type_where(t)}')")
            return "0", off
        n, off = self.uint(ind, off, t.number_of_bits if t.minimum != t.maximum else 0, t.minimum)
        if not t.has_extension_marker and t.maximum < t.minimum + 2**t.number_of_bits - 1:
            self.emit(ind, f"if {n} > {t.maximum}: raise Bad('size of {type_where(t)} > {t.maximum}')")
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
        self.emit(ind + 1, f"if {n} >= 192: raise Slow('fragmented length: {type_where(t)}')")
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
