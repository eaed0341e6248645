"""Reading a damaged log chunk by chunk, so one bad chunk costs that chunk and nothing more.

A finished MCAP file ends with a summary: every schema and channel, and an index of every
chunk (offset, length) and metadata record. With it each chunk can be read on its own, its
CRC checked, and a chunk that fails (a flipped bit, a torn write) skipped while every intact
chunk before and after it is kept. Without a summary (a recorder killed mid-write) the file
is read as a stream; at a bad record the reader looks ahead for the next record that parses
as a whole chunk with a good CRC and goes on from there.
"""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from mmap import mmap
from typing import BinaryIO

from mcap.records import Channel, Chunk, ChunkIndex, Footer, MetadataIndex, Schema
from mcap.stream_reader import StreamReader

Buffer = bytes | mmap

MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_CHUNK = 0x02, 0x06
FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, record length, summary start, summary offset start, crc
RECORD_LIMIT = 1 << 30


@dataclass
class SalvageResult:
    """How the salvage went: which path, how many chunks were kept or skipped, and why."""

    indexed: bool = False
    chunks_ok: int = 0
    chunks_bad: int = 0
    bad: list[str] = field(default_factory=list)  # "offset: error", the first few

    def skip(self, offset: int, err: Exception) -> None:
        self.chunks_bad += 1
        if len(self.bad) < 20:
            self.bad.append(f"{offset}: {type(err).__name__}: {str(err)[:120]}")


def _records(data: bytes) -> Iterator[object]:
    """Every record of ``data`` (no magic), chunks opened with CRCs checked; raises at a bad one."""
    reader = StreamReader(io.BytesIO(data), skip_magic=True, validate_crcs=True, record_size_limit=RECORD_LIMIT)
    it = reader.records
    while True:
        try:
            yield next(it)
        except StopIteration:
            return
        except EOFError:
            return  # ran off the end of a slice: it held whole records only
        except Exception as err:
            if type(err).__name__ == "EndOfFile" and reader._stream.count >= len(data):
                return
            raise


def footer_of(f: BinaryIO) -> Footer | None:
    """The file's footer if the file ends with one and the magic."""
    size = f.seek(0, os.SEEK_END)
    if size < len(MAGIC) * 2 + FOOTER_LEN:
        return None
    f.seek(size - len(MAGIC) - FOOTER_LEN)
    tail = f.read(FOOTER_LEN + len(MAGIC))
    if tail[-len(MAGIC) :] != MAGIC or tail[0] != OP_FOOTER:
        return None
    length, start, offset_start, crc = struct.unpack("<QQQI", tail[1:FOOTER_LEN])
    if length != FOOTER_LEN - 9 or start >= size:
        return None
    return Footer(summary_start=start, summary_offset_start=offset_start, summary_crc=crc)


def indexed_records(path: str | os.PathLike, result: SalvageResult) -> Iterator[object] | None:
    """Records through the summary index (schemas and channels first, then each chunk and
    metadata record on its own); None when the file has no readable summary."""
    with open(path, "rb") as f:
        footer = footer_of(f)
        if footer is None or footer.summary_start == 0:
            return None
        size = f.seek(0, os.SEEK_END)
        f.seek(footer.summary_start)
        summary = f.read(size - len(MAGIC) - FOOTER_LEN - footer.summary_start)
    try:
        head = list(_records(summary))
    except Exception:  # a damaged summary: fall back to streaming
        return None
    if not any(isinstance(r, ChunkIndex) for r in head):
        return None
    result.indexed = True
    return _walk_index(path, head, result)


def _walk_index(path: str | os.PathLike, head: list[object], result: SalvageResult) -> Iterator[object]:
    with open(path, "rb") as f:
        for r in head:
            if isinstance(r, (Schema, Channel)):
                yield r
        places = [(r.chunk_start_offset, r.chunk_length, True) for r in head if isinstance(r, ChunkIndex)]
        places += [(r.offset, r.length, False) for r in head if isinstance(r, MetadataIndex)]
        for offset, length, is_chunk in sorted(places):
            f.seek(offset)
            try:
                recs = list(_records(f.read(length)))
            except Exception as err:
                result.skip(offset, err)
                continue
            result.chunks_ok += is_chunk
            yield from recs


def _chunk_at(data: Buffer, pos: int) -> bool:
    """Does a whole chunk record with a good CRC start at ``data[pos]``?"""
    if data[pos] != OP_CHUNK or pos + 9 > len(data):
        return False
    (length,) = struct.unpack_from("<Q", data, pos + 1)
    if not 40 <= length <= len(data) - pos - 9:
        return False
    try:
        recs = list(_records(data[pos : pos + 9 + length]))
    except Exception:
        return False
    return bool(recs)


def resync(data: Buffer, start: int) -> int | None:
    """Offset of the next intact chunk at or after ``start`` (linear scan), or None."""
    pos = data.find(bytes([OP_CHUNK]), start)
    while pos != -1:
        if _chunk_at(data, pos):
            return pos
        pos = data.find(bytes([OP_CHUNK]), pos + 1)
    return None


__all__ = ["SalvageResult", "indexed_records", "resync", "footer_of", "Chunk"]
