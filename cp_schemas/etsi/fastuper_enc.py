"""Code generation for ``cp_schemas.etsi.fastuper``: the encoder writer."""

from __future__ import annotations

from typing import Any

from .fastuper_gen import SUPPORTED_TYPES, SourceWriter, type_kind, type_where


class EncoderWriter(SourceWriter):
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
        kind = type_kind(t)
        method = getattr(self, f"e_{kind}", None)
        if kind not in SUPPORTED_TYPES or method is None:
            self.emit(ind, f"raise Slow('unsupported: {type_where(t)}')")
            return k
        out: int = method(t, src, ind, acc, cnt, k)
        return out

    def uint(self, t: Any, value: str, ind: int, acc: str, nb: int, ext: bool) -> int:
        """Append ``value`` (already offset) in ``nb`` bits, after a 0 extension bit if ``ext``."""
        if nb == 0:
            self.emit(ind, f"if {value}: raise Slow('range: {type_where(t)}')")
        else:
            self.emit(ind, f"if {value} >> {nb}: raise Slow('range: {type_where(t)}')")
        if nb + ext:
            self.put(ind, acc, value if nb else "0", nb + ext)
        return nb + ext

    def e_Integer(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        if t.number_of_bits is None:
            self.emit(ind, f"raise Slow('unconstrained: {type_where(t)}')")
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
        self.emit(ind, f"if {i} is None: raise Slow('enumeration value: {type_where(t)}')")
        ext = int(t.additions_index_to_data is not None)
        nb: int = t.root_number_of_bits
        if nb + ext:
            self.put(ind, acc, i if nb else "0", nb + ext)
        return k + nb + ext

    def e_Sequence(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        d = self.tmp("d")
        self.emit(ind, f"{d} = {src}")
        if t.additions:  # additions known to the ASN.1: only the root is fast
            roots = self.const(frozenset(m.name for m in t.root_members))
            self.emit(ind, f"if not {roots}.issuperset({d}): raise Slow('extension: {type_where(t)}')")
        head = [] if t.additions is None else ["0"]
        flags = {}
        for m in t.optionals:
            if m.has_default() and (m.optional or type_kind(m) == "BitString"):
                self.emit(ind, f"raise Slow('default member: {type_where(m)}')")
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
            self.emit(ind, f"raise Slow('huge choice: {type_where(t)}')")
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
        self.emit(ind, f"else: raise Slow('choice alternative: {type_where(t)}')")
        return k

    def size(self, t: Any, n: str, ind: int, acc: str) -> int:
        if t.number_of_bits is None:
            self.emit(ind, f"raise Slow('unbounded size: {type_where(t)}')")
            return 0
        self.emit(ind, f"if not {t.minimum} <= {n} <= {t.maximum}: raise Slow('size: {type_where(t)}')")
        nb = t.number_of_bits if t.minimum != t.maximum else 0
        ext = bool(t.has_extension_marker)
        if nb + ext:
            self.put(ind, acc, f"({n} - {t.minimum})" if nb else "0", nb + ext)
        return nb + ext

    def sized(self, src: str, ind: int) -> tuple[str, str]:
        """Temporaries holding ``src`` and its length."""
        v, n = self.tmp("v"), self.tmp("n")
        self.emit(ind, f"{v} = {src}")
        self.emit(ind, f"{n} = len({v})")
        return v, n

    def e_SequenceOf(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        (lst, n), el, a2, c2 = self.sized(src, ind), self.tmp("el"), self.tmp("a"), self.tmp("m")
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
        b, n = self.sized(src, ind)
        k = self.flush(ind, cnt, k + self.size(t, n, ind, acc))
        self.octets(b, n, ind, acc, cnt)
        return k

    def e_OpenType(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        b, n = self.sized(src, ind)
        k = self.flush(ind, cnt, k)
        self.emit(ind, f"if {n} < 128:")
        self.emit(ind + 1, f"{acc} = {acc} << 8 | {n}")
        self.emit(ind + 1, f"{cnt} += 8")
        self.emit(ind, f"elif {n} < 16384:")
        self.emit(ind + 1, f"{acc} = {acc} << 16 | 0x8000 | {n}")
        self.emit(ind + 1, f"{cnt} += 16")
        self.emit(ind, f"else: raise Slow('fragmented length: {type_where(t)}')")
        self.octets(b, n, ind, acc, cnt)
        return k

    def e_BitString(self, t: Any, src: str, ind: int, acc: str, cnt: str, k: int) -> int:
        b, n = self.tmp("b"), self.tmp("n")
        self.emit(ind, f"{b}, {n} = {src}")
        if t.has_named_bits:  # asn1tools' own trailing-zero rule (X.691 16.2 for named bits)
            self.emit(ind, f"if not {t.minimum} <= {n} <= {t.maximum}: raise Slow('size: {type_where(t)}')")
            self.emit(ind, f"{b}, {n} = {self.const(t.rstrip_zeros)}({b}, {n})")
        k = self.flush(ind, cnt, k + self.size(t, n, ind, acc))
        self.emit(ind, f"if {n}:")
        self.emit(ind + 1, f"{acc} = {acc} << {n} | int.from_bytes({b}, 'big') >> (8 * len({b}) - {n})")
        self.emit(ind + 1, f"{cnt} += {n}")
        return k
