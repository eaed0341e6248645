"""Crash-safe MCAP writer for bus traffic.

Crash safety: the mcap ``Writer`` keeps its open chunk in memory, and the summary and
indexes are written only by ``finish()``. We finish the open chunk and flush the file to the
OS at least every ``flush_interval_s`` (0.25 s by default), so a SIGKILL loses at most that
much data; the rest is complete records that ``recover()`` (see ``reader.py``) turns back
into an indexed file. ``fsync=True`` additionally survives power loss, at a cost.

Size: chunks close by time (the flush interval), not by size -- the size bound
(``CHUNK_BYTES``, 16 MiB) is far above what a flush interval holds -- so one chunk holds
every message of its quarter second and zstd finds what consecutive messages repeat (grid
cells, occluders, report fields); they are compressed at zstd level ``ZSTD_LEVEL`` (9), not
zstd's default 3: a quarter smaller file for the demo run than level 3 for 1-2 % of a core
more (``cp-bench grids --breakdown``, docs/benchmarks.md).

Every I/O failure (disk full, unwritable path, removed directory) is raised as
``RecordingError`` with the path and the OS reason: the caller stops with a clear message
and a non-zero exit, never silently.
"""

from __future__ import annotations

import base64
import json
import os
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import mcap.writer
import pydantic_core
import zstandard
from mcap.writer import CompressionType, Writer

from cp_schemas import codec
from cp_schemas.errors import StorageError

from . import attribution, grid_store, registry, visuals

PROFILE = ""
LIBRARY = "cp-hybrid sim_bridge.mcap_io"
MAX_REJECTED_PAYLOAD = 256 * 1024
CHUNK_BYTES = 16 * 1024 * 1024
ZSTD_LEVEL = 9
FIRST_RELEASE = {"chunk_size": 256 * 1024, "zstd_level": 3}
"""The writer settings of the first release (the baseline ``cp-bench grids`` compares with)."""


class _ChunkZstd:
    """Stands in for the ``zstandard`` module inside ``mcap.writer``, whose Writer compresses
    each chunk with ``zstandard.compress(data)`` -- zstd's default level, with no option for
    another. The level is the calling thread's ``LogWriter``'s (set around each call into
    its Writer); any other mcap Writer keeps the default."""

    def __init__(self) -> None:
        self.local = threading.local()

    def compress(self, data: bytes) -> bytes:
        return zstandard.compress(data, getattr(self.local, "level", 3))

    def __getattr__(self, name: str) -> Any:
        return getattr(zstandard, name)


def _install_chunk_zstd() -> _ChunkZstd:
    current: Any = getattr(mcap.writer, "zstandard", None)
    if isinstance(current, _ChunkZstd):  # this module imported again
        return current
    if current is not zstandard:
        raise ImportError("mcap.writer no longer compresses chunks with the zstandard module: update _ChunkZstd")
    proxy = _ChunkZstd()
    mcap.writer.zstandard = proxy  # type: ignore[assignment]
    return proxy


_CHUNK_ZSTD = _install_chunk_zstd()


@contextmanager
def chunk_zstd_level(level: int) -> Iterator[None]:
    """Chunks that mcap Writers close in this thread meanwhile are compressed at ``level``."""
    before = getattr(_CHUNK_ZSTD.local, "level", 3)
    _CHUNK_ZSTD.local.level = level
    try:
        yield
    finally:
        _CHUNK_ZSTD.local.level = before


class RecordingError(StorageError, RuntimeError):
    """The recording cannot go on (I/O error). The message names the file and the cause."""


@dataclass
class WriterStats:
    messages: int = 0
    raw: int = 0
    visual: int = 0
    rejected: int = 0
    bytes_in: int = 0
    files: list[str] = field(default_factory=list)
    rejected_by_reason: Counter = field(default_factory=Counter)


def rotated_path(base: Path, index: int) -> Path:
    return base.with_name(f"{base.stem}_{index:04d}{base.suffix or '.mcap'}")


class LogWriter:
    """Write raw bus messages, their visual twins and rejections into MCAP file(s).

    ``record(key, payload, receive_ns)`` is the one call a recorder needs: it decodes the
    payload with the contract's codec, writes the raw bytes unchanged on the key's channel
    (log_time = receive time, publish_time = the message's generation stamp) plus the
    Foxglove channels, or, when decoding fails, a ``RejectedMessage`` on ``cp/_rejected``.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        rotate_bytes: int | None = None,
        rotate_s: float | None = None,
        chunk_size: int = CHUNK_BYTES,
        flush_interval_s: float = 0.25,
        compression: CompressionType = CompressionType.ZSTD,
        zstd_level: int = ZSTD_LEVEL,
        visuals: bool = True,
        fsync: bool = False,
        metadata: dict[str, str] | None = None,
    ) -> None:
        self.base = Path(path)
        self.rotate_bytes = rotate_bytes
        self.rotate_s = rotate_s
        self.chunk_size = chunk_size
        self.flush_interval_s = flush_interval_s
        self.compression = compression
        if not 1 <= zstd_level <= 22:
            raise ValueError(f"zstd level {zstd_level} is not in 1..22")
        self.zstd_level = zstd_level
        self.visuals = visuals
        self.fsync = fsync
        self.metadata = dict(metadata or {})
        self.end_metadata: dict[str, str] = {}
        # optional callable(topic, schema_name, data, log_time_ns, encoding="json"), e.g. LiveView.log
        self.visual_sink: Callable[..., None] | None = None
        self.stats = WriterStats()
        self._index = 0
        self._file: BinaryIO | None = None
        self._writer: Writer | None = None
        self._schemas: dict[str, int] = {}
        self._sources = attribution.SourceLog()
        self._channels: dict[str, int] = {}
        self._opened_mono = 0.0
        self._last_flush = 0.0
        self._closed = False
        self._failed = False
        self._open_next()

    # --- files ---------------------------------------------------------------------

    @property
    def current_path(self) -> Path:
        if self.rotate_bytes or self.rotate_s:
            return rotated_path(self.base, self._index)
        return self.base

    def _io(self, what: str, fn, *args, **kwargs):
        try:
            with chunk_zstd_level(self.zstd_level):  # a chunk may close in any call into the Writer
                return fn(*args, **kwargs)
        except OSError as err:
            self._failed = True
            reason = err.strerror or str(err)
            raise RecordingError(f"cannot {what} {self.current_path}: {reason} (errno {err.errno})") from err

    def _open_next(self) -> None:
        path = self.current_path
        self._file = file = self._io("open", open, path, "wb", buffering=1024 * 1024)
        self._writer = writer = Writer(
            file,
            chunk_size=self.chunk_size,
            compression=self.compression,
        )
        self._schemas.clear()
        self._channels.clear()
        self._sources.reset()
        self._io("write", writer.start, PROFILE, LIBRARY)
        meta = {"file_index": str(self._index), "started_utc_ns": str(time.time_ns()), **self.metadata}
        self._io("write", writer.add_metadata, "cp_hybrid.recording", meta)
        self._io("flush", file.flush)
        self.stats.files.append(str(path))
        self._opened_mono = time.monotonic()
        self._last_flush = self._opened_mono

    def _finish_current(self) -> None:
        if self._writer is None:
            return
        assert self._file is not None  # a writer always has its file
        summary = {
            "messages": str(self.stats.messages),
            "rejected": str(self.stats.rejected),
            "rejected_by_reason": json.dumps(dict(self.stats.rejected_by_reason), sort_keys=True),
            "finished_utc_ns": str(time.time_ns()),
            **self.end_metadata,
        }
        self._io("write", self._writer.add_metadata, "cp_hybrid.recording.end", summary)
        self._io("finish", self._writer.finish)
        self._io("flush", self._file.flush)
        if self.fsync:
            self._io("sync", os.fsync, self._file.fileno())
        self._io("close", self._file.close)
        self._writer = None
        self._file = None

    def _maybe_rotate(self) -> None:
        assert self._file is not None  # called only while a file is open
        if (
            self.rotate_bytes
            and self._file.tell() >= self.rotate_bytes
            or self.rotate_s
            and time.monotonic() - self._opened_mono >= self.rotate_s
        ):
            pass
        else:
            return
        self._finish_current()
        self._index += 1
        self._open_next()

    # --- registry ------------------------------------------------------------------

    def _schema_id(self, name: str, data_fn, encoding: str) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            assert self._writer is not None  # channels are registered only while a file is open
            sid = self._writer.register_schema(name, encoding, data_fn())
            self._schemas[name] = sid
        return sid

    def _channel_id(self, topic: str, schema: str, data_fn, meta: dict[str, str], protobuf: bool = False) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schema_id(schema, data_fn, grid_store.PROTOBUF if protobuf else registry.SCHEMA_ENCODING)
            encoding = grid_store.PROTOBUF if protobuf else registry.MESSAGE_ENCODING
            assert self._writer is not None
            cid = self._writer.register_channel(topic, encoding, sid, meta)
            self._channels[topic] = cid
        return cid

    # --- writing -------------------------------------------------------------------

    def _add(self, cid: int, log_time: int, data: bytes, publish_time: int) -> None:
        assert self._writer is not None  # writes come only while a file is open (_check_open)
        self._io("write", self._writer.add_message, cid, log_time, data, publish_time)
        self.stats.messages += 1

    def write_raw(
        self,
        key: str,
        payload: bytes,
        log_time_ns: int,
        publish_time_ns: int,
        model,
        stored: bytes | None = None,
        cells_topic: str = "",
    ) -> None:
        """``stored``: what to write instead of ``payload`` (a grid's envelope, see
        ``grid_store``); ``cells_topic``: the visual topic holding that grid's cells."""
        meta = {"cp.kind": registry.KIND_RAW, "cp.model": model.__name__}
        if cells_topic:
            meta[grid_store.META_CELLS_TOPIC] = cells_topic
        cid = self._channel_id(key, registry.schema_name(model), lambda: registry.model_schema_bytes(model), meta)
        self._add(cid, log_time_ns, bytes(payload if stored is None else stored), publish_time_ns)
        self.stats.raw += 1
        self.stats.bytes_in += len(payload)

    def write_grid(self, key: str, payload: bytes, msg, log_time_ns: int, publish_time_ns: int) -> None:
        """A grid message, stored once: its cells in the protobuf foxglove.Grid visual
        channel, the rest on the raw channel (``grid_store``)."""
        topic = registry.viz_topics(key)["grid"]
        data = grid_store.visual_bytes(msg.grid)
        cid = self._channel_id(
            topic, visuals.GRID, grid_store.schema_bytes, {"cp.kind": registry.KIND_VISUAL}, protobuf=True
        )
        self._add(cid, log_time_ns, data, publish_time_ns)
        self.stats.visual += 1
        if self.visual_sink is not None:
            self.visual_sink(topic, visuals.GRID, data, log_time_ns, grid_store.PROTOBUF)
        self.write_raw(
            key,
            payload,
            log_time_ns,
            publish_time_ns,
            type(msg),
            stored=grid_store.split(payload, msg.grid),
            cells_topic=topic,
        )

    def write_visual(self, topic: str, schema_name: str, obj: dict, log_time_ns: int, publish_time_ns: int) -> None:
        cid = self._channel_id(
            topic, schema_name, lambda: visuals.schema_bytes(schema_name), {"cp.kind": registry.KIND_VISUAL}
        )
        data = pydantic_core.to_json(obj)  # ~5x faster than json.dumps
        self._add(cid, log_time_ns, data, publish_time_ns)
        self.stats.visual += 1
        if self.visual_sink is not None:
            self.visual_sink(topic, schema_name, data, log_time_ns)

    def write_rejected(self, key: str, payload: bytes, rejection: codec.Rejected, log_time_ns: int) -> None:
        kept = bytes(payload[:MAX_REJECTED_PAYLOAD])
        rec = registry.RejectedMessage(
            key=key,
            reason=rejection.reason,
            field=rejection.field,
            detail=rejection.detail,
            receive_time_ns=log_time_ns,
            payload_size=len(payload),
            payload_b64=base64.b64encode(kept).decode(),
            truncated=len(kept) < len(payload),
        )
        model = registry.RejectedMessage
        cid = self._channel_id(
            registry.REJECTED_TOPIC,
            registry.schema_name(model),
            lambda: registry.model_schema_bytes(model),
            {"cp.kind": registry.KIND_REJECTED},
        )
        self._add(cid, log_time_ns, rec.model_dump_json().encode(), log_time_ns)
        self.stats.rejected += 1
        self.stats.rejected_by_reason[rejection.label] += 1
        self.stats.bytes_in += len(payload)

    def write_attribution(
        self, key: str, log_time_ns: int, source: str, attachment: bytes | None, status: str = ""
    ) -> None:
        """The sender and signature of the message just written, when the log does not know
        them yet (``attribution``)."""
        rec = self._sources.record_for(key, log_time_ns, source, attachment, status)
        if rec is not None:
            self.write_attribution_bytes(rec.model_dump_json().encode(), log_time_ns)

    def write_attribution_bytes(self, data: bytes, log_time_ns: int) -> None:
        """One record on ``cp/_attribution`` as given (tests write damaged ones with it)."""
        cid = self._channel_id(
            attribution.TOPIC,
            attribution.SCHEMA_NAME,
            lambda: registry.model_schema_bytes(attribution.Attribution),
            {"cp.kind": attribution.KIND},
        )
        self._add(cid, log_time_ns, data, log_time_ns)

    def record(
        self,
        key: str,
        payload: bytes,
        receive_ns: int,
        attachment: bytes | None = None,
        source: str = "",
        status: str = "",
    ) -> Any:
        """Decode and write one bus message, and after it who sent it (``write_attribution``).
        Returns the decoded model, or None if rejected."""
        self._check_open()
        model = registry.model_for_key(key)
        try:
            if model is None:
                raise codec.Rejected("unknown_key", "", f"no message model for key {key!r}")
            msg = codec.decode(model, payload)
        except codec.Rejected as rej:
            self.write_rejected(key, payload, rej, receive_ns)
            self.tick()
            return None
        d = registry.describe(key, msg, with_visuals=self.visuals)
        if self.visuals and isinstance(msg, registry.GRID_MODELS):
            self.write_grid(key, payload, msg, receive_ns, d.stamp_ns)
        else:
            self.write_raw(key, payload, receive_ns, d.stamp_ns, d.model)
        self.write_attribution(key, receive_ns, source, attachment, status)
        for topic, schema_name, obj in d.visuals:
            self.write_visual(topic, schema_name, obj, receive_ns, d.stamp_ns)
        self.tick()
        return msg

    def _check_open(self) -> None:
        if self._closed or self._failed:
            raise RecordingError(f"writer for {self.current_path} is closed")

    def tick(self) -> None:
        """Flush when the flush interval has passed; rotate when due. Call it when idle too."""
        if self._writer is None:
            return
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval_s:
            self.flush()
        self._maybe_rotate()

    def flush(self) -> None:
        if self._writer is None:
            return
        self._io("write", self._writer.flush)
        if self.fsync:
            assert self._file is not None  # a writer always has its file
            self._io("sync", os.fsync, self._file.fileno())
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Finish the file (summary, indexes). Raises RecordingError on I/O failure."""
        if self._closed:
            return
        self._closed = True
        if self._failed:
            self.abort()
            return
        self._finish_current()

    def abort(self) -> None:
        """Close the file handle after a failure without raising; what is on disk stays."""
        self._closed = True
        f, self._file, self._writer = self._file, None, None
        if f is not None:
            try:
                f.close()
            except OSError:
                pass

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is None:
            self.close()
        else:
            self.abort()
