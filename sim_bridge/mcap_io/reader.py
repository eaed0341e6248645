"""Reading logs: tolerant streaming, ``info`` statistics and ``recover`` (salvage).

Everything here streams the file record by record (``mcap.stream_reader.StreamReader``),
so it works on finished files and on files a crashed recorder left behind (no summary,
last chunk cut off): reading stops at the first truncated or corrupt record and reports
where.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from . import grid_store, registry, salvage
from .grid_store import GridJoiner

if TYPE_CHECKING:
    from jsonschema.protocols import Validator


@dataclass
class LogMessage:
    topic: str
    channel: Channel
    schema: Schema | None
    message: Message

    @property
    def kind(self) -> str:
        k = self.channel.metadata.get("cp.kind")
        if k:
            return k
        if self.topic == registry.REJECTED_TOPIC:
            return registry.KIND_REJECTED
        return registry.KIND_VISUAL if self.topic.startswith(registry.VIZ_PREFIX) else registry.KIND_RAW


@dataclass
class StreamResult:
    """How a stream read ended: ``complete`` when the footer was reached."""

    complete: bool = False
    error: str = ""
    good_bytes: int = 0
    file_bytes: int = 0


def iter_records(path: str | os.PathLike, result: StreamResult | None = None) -> Iterator[object]:
    """Every record in file order (chunks opened); stops quietly at a bad/truncated record
    and fills ``result``."""
    result = result if result is not None else StreamResult()
    result.file_bytes = os.path.getsize(path)
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=1 << 30)
        it = reader.records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                result.complete = True
                result.good_bytes = result.file_bytes
                return
            except Exception as err:  # EndOfFile, bad chunk, bad magic, decompression error...
                result.error = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
                if result.good_bytes == 0:
                    result.error = f"not an MCAP file, or empty ({result.error})"
                return
            result.good_bytes = reader._stream.count
            if isinstance(rec, Footer):
                result.complete = True
            yield rec


def iter_messages(path: str | os.PathLike, result: StreamResult | None = None) -> Iterator[LogMessage]:
    """Every message in file order. Raw grid messages come back whole: their cells, stored
    once in the visual channel, are put back (``grid_store``)."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    joiner = GridJoiner()
    for rec in iter_records(path, result):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                continue
            if ch.message_encoding == grid_store.PROTOBUF:
                joiner.visual(ch.topic, rec.data)
            elif grid_store.META_CELLS_TOPIC in ch.metadata:
                data = joiner.raw(ch.metadata[grid_store.META_CELLS_TOPIC], rec.data)
                if data is not rec.data:
                    rec = Message(
                        channel_id=rec.channel_id,
                        sequence=rec.sequence,
                        log_time=rec.log_time,
                        publish_time=rec.publish_time,
                        data=data,
                    )
            yield LogMessage(ch.topic, ch, schemas.get(ch.schema_id), rec)


def iter_models(path: str | os.PathLike, keys: list[str] | None = None, result: StreamResult | None = None):
    """Raw messages of a log decoded to wire models, for offline evaluation:
    yields ``(key, model, log_time_ns, publish_time_ns)``. Malformed payloads are skipped
    (counted in ``result.error`` only if the file itself is damaged). ``keys``: Zenoh key
    expressions to keep (default all)."""
    import zenoh

    from cp_schemas import codec

    patterns = [zenoh.KeyExpr(k) for k in (keys or ["**"])]
    hit: dict[str, bool] = {}
    for lm in iter_messages(path, result):
        if lm.kind != registry.KIND_RAW:
            continue
        ok = hit.get(lm.topic)
        if ok is None:
            ok = hit[lm.topic] = any(p.intersects(zenoh.KeyExpr(lm.topic)) for p in patterns)
        if not ok:
            continue
        model = (registry.model_for_schema_name(lm.schema.name) if lm.schema else None) or registry.model_for_key(
            lm.topic
        )
        if model is None:
            continue
        try:
            msg = codec.decode(model, lm.message.data)
        except codec.Rejected:
            continue
        yield lm.topic, msg, lm.message.log_time, lm.message.publish_time


# --- info ------------------------------------------------------------------------------


@dataclass
class ChannelInfo:
    topic: str
    kind: str
    schema: str
    count: int = 0
    bytes: int = 0
    first_ns: int = 0
    last_ns: int = 0

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass
class LogInfo:
    path: str
    channels: dict[str, ChannelInfo] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    messages: int = 0
    rejected_by_reason: Counter = field(default_factory=Counter)
    rejected_examples: list[str] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    stream: StreamResult = field(default_factory=StreamResult)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9 if self.messages else 0.0

    @property
    def rejected(self) -> int:
        return sum(self.rejected_by_reason.values())

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "complete": self.stream.complete,
            "error": self.stream.error,
            "messages": self.messages,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "rejected": self.rejected,
            "rejected_by_reason": dict(self.rejected_by_reason),
            "channels": [
                {**vars(c), "rate_hz": c.rate_hz}
                for c in sorted(self.channels.values(), key=lambda c: (c.kind, c.topic))
            ],
            "metadata": self.metadata,
        }


def info(path: str | os.PathLike) -> LogInfo:
    out = LogInfo(str(path))
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    per_id: dict[int, ChannelInfo] = {}
    for rec in iter_records(path, out.stream):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            out.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Message):
            ci = per_id.get(rec.channel_id)
            if ci is None:
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                sch = schemas.get(ch.schema_id)
                lm = LogMessage(ch.topic, ch, sch, rec)
                ci = out.channels.setdefault(ch.topic, ChannelInfo(ch.topic, lm.kind, sch.name if sch else ""))
                ci.first_ns = rec.log_time
                per_id[rec.channel_id] = ci
            ci.count += 1
            ci.bytes += len(rec.data)
            ci.first_ns = min(ci.first_ns, rec.log_time)
            ci.last_ns = max(ci.last_ns, rec.log_time)
            if out.messages == 0:
                out.start_ns = out.end_ns = rec.log_time
            out.start_ns = min(out.start_ns, rec.log_time)
            out.end_ns = max(out.end_ns, rec.log_time)
            out.messages += 1
            if ci.kind == registry.KIND_REJECTED:
                try:
                    r = json.loads(rec.data)
                    label = f"{r.get('reason')}:{r['field']}" if r.get("field") else str(r.get("reason"))
                    out.rejected_by_reason[label] += 1
                    if len(out.rejected_examples) < 5:
                        out.rejected_examples.append(f"{r.get('key')}: {label} {r.get('detail', '')[:80]}")
                except (ValueError, KeyError, TypeError):
                    out.rejected_by_reason["unreadable_rejection_record"] += 1
    return out


def format_info(li: LogInfo) -> str:
    def t(ns: int) -> str:
        utc = datetime.fromtimestamp(ns / 1e9, tz=UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")[:-4] + "Z"
        return f"{utc} ({ns / 1e9:.3f})"

    lines = [
        f"file:      {li.path}",
        f"state:     {'complete' if li.stream.complete else 'INCOMPLETE (' + (li.stream.error or 'no footer') + '; try cp-record --recover)'}",
        f"messages:  {li.messages}",
        f"time span: {t(li.start_ns)} .. {t(li.end_ns)}  = {li.duration_s:.3f} s (receive time)",
        f"rejected:  {li.rejected}" + (f"  {dict(li.rejected_by_reason)}" if li.rejected else ""),
    ]
    for ex in li.rejected_examples:
        lines.append(f"           e.g. {ex}")
    lines.append("channels:")
    w = max([len(c.topic) for c in li.channels.values()] + [5])
    lines.append(f"  {'topic':<{w}}  {'kind':<8} {'schema':<28} {'count':>8} {'rate Hz':>9} {'bytes':>12}")
    for c in sorted(li.channels.values(), key=lambda c: (c.kind != registry.KIND_RAW, c.kind, c.topic)):
        lines.append(f"  {c.topic:<{w}}  {c.kind:<8} {c.schema:<28} {c.count:>8} {c.rate_hz:>9.2f} {c.bytes:>12}")
    return "\n".join(lines)


def _own_model(schema: Schema) -> type | None:
    """The wire model whose generated JSON Schema is exactly the stored one, if any: its
    messages are checked by the codec (pydantic-core, linear time; the pure-Python
    ``jsonschema`` took 25 s on one 14.6 MB GroundTruth), everything else by ``jsonschema``."""
    model = registry.model_for_schema_name(schema.name)
    if model is not None and bytes(schema.data) == registry.model_schema_bytes(model):
        return model
    return None


def validate(path: str | os.PathLike, max_errors: int = 20) -> tuple[int, list[str], StreamResult]:
    """Validate every message against the JSON Schema stored with its channel (``jsonschema``
    encoding): returns (messages checked, error lines, how the stream ended)."""
    import jsonschema

    from cp_schemas import codec

    validators: dict[int, Validator | type] = {}
    errors: list[str] = []
    checked = 0
    res = StreamResult()
    for lm in iter_messages(path, res):
        if lm.schema is None or lm.schema.encoding != registry.SCHEMA_ENCODING:
            continue
        v = validators.get(lm.schema.id)
        if v is None:
            sch = json.loads(lm.schema.data)
            v = validators[lm.schema.id] = _own_model(lm.schema) or jsonschema.validators.validator_for(sch)(sch)
        checked += 1
        if isinstance(v, type):
            try:
                codec.decode(v, lm.message.data)
            except codec.Rejected as rej:
                errors.append(
                    f"{lm.topic} @ {lm.message.log_time}: {lm.schema.name} {rej}"[:300]
                    if len(errors) < max_errors
                    else ""
                )
            continue
        try:
            doc = json.loads(lm.message.data)
        except ValueError as err:
            errors.append(f"{lm.topic} @ {lm.message.log_time}: not JSON: {err}")
            continue
        bad = next(iter(v.iter_errors(doc)), None)
        if bad is not None and len(errors) < max_errors:
            where = "/".join(str(p) for p in bad.absolute_path)
            errors.append(f"{lm.topic} @ {lm.message.log_time}: {lm.schema.name} {where}: {bad.message[:160]}")
        elif bad is not None:
            errors.append("")
    return checked, errors, res


# --- recover ---------------------------------------------------------------------------


@dataclass
class RecoverReport:
    src: str
    dst: str
    messages: int = 0
    channels: int = 0
    schemas: int = 0
    metadata: int = 0
    attachments: int = 0
    first_ns: int = 0
    last_ns: int = 0
    good_bytes: int = 0
    file_bytes: int = 0
    complete: bool = False
    error: str = ""
    salvage: salvage.SalvageResult = field(default_factory=salvage.SalvageResult)

    @property
    def lost_bytes(self) -> int:
        return max(0, self.file_bytes - self.good_bytes)

    def summary(self) -> str:
        span = (self.last_ns - self.first_ns) / 1e9 if self.messages else 0.0
        head = f"salvaged {self.messages} messages on {self.channels} channels ({span:.3f} s of log) into {self.dst}"
        sv = self.salvage
        if sv.indexed or sv.chunks_bad:
            bad = f"; skipped at {', '.join(sv.bad[:3])}" if sv.bad else ""
            if sv.indexed:
                return (
                    f"{head}; {sv.chunks_ok} chunks kept, {sv.chunks_bad} damaged chunks skipped "
                    f"(through the summary's chunk index){bad}"
                )
            return (
                f"{head}; {sv.chunks_bad} damaged regions skipped, reading resumed at the next intact "
                f"chunk after each (no summary in the source){bad}"
            )
        pct = 100.0 * self.lost_bytes / self.file_bytes if self.file_bytes else 0.0
        state = (
            "source was complete"
            if self.complete
            else f"source cut at byte {self.good_bytes}: {self.error or 'no footer'}"
        )
        return f"{head}; lost {self.lost_bytes} of {self.file_bytes} bytes ({pct:.2f}%) at the end; {state}"

    @property
    def damaged(self) -> bool:
        return not self.complete or self.salvage.chunks_bad > 0


def _salvage_records(src: str | os.PathLike, res: StreamResult, sv: salvage.SalvageResult) -> Iterator[object]:
    """Every intact record of ``src``: through the summary index when there is one, else by
    stream, resyncing at the next intact chunk after each bad record."""
    res.file_bytes = os.path.getsize(src)
    indexed = salvage.indexed_records(src, sv)
    if indexed is not None:
        yield from indexed
        res.complete, res.good_bytes = sv.chunks_bad == 0, res.file_bytes
        res.error = "" if res.complete else f"{sv.chunks_bad} damaged chunk(s)"
        return
    yield from iter_records(src, res)
    if res.complete or res.good_bytes == 0:
        return
    import mmap

    with open(src, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
        pos = res.good_bytes
        while (nxt := salvage.resync(data, pos + 1)) is not None:
            sv.skip(pos, ValueError(res.error))
            f.seek(nxt)
            reader = StreamReader(f, skip_magic=True, validate_crcs=True, record_size_limit=1 << 30)
            sv.chunks_ok += 1  # at least the chunk resync found intact
            try:
                for rec in reader.records:
                    yield rec
                    if isinstance(rec, Footer):
                        return
            except Exception as err:
                res.error = f"{type(err).__name__}: {err}"
            pos = nxt + max(reader._stream.count, 1)


def recover(src: str | os.PathLike, dst: str | os.PathLike) -> RecoverReport:
    """Stream-read ``src`` until its end or its first bad record and rewrite everything read
    (schemas, channels, messages, metadata, attachments) into a complete, indexed ``dst``."""
    if Path(src).resolve() == Path(dst).resolve():
        raise ValueError("recover: output must differ from input")
    rep = RecoverReport(str(src), str(dst))
    res = StreamResult()
    schema_map: dict[int, int] = {}
    chan_map: dict[int, int] = {}
    pending_channels: dict[int, Channel] = {}
    with open(dst, "wb") as f:
        w = Writer(f, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
        w.start("", "cp-hybrid cp-record --recover")
        for rec in _salvage_records(src, res, rep.salvage):
            if isinstance(rec, Schema):
                if rec.id not in schema_map:
                    schema_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                    rep.schemas += 1
            elif isinstance(rec, Channel):
                if rec.id not in chan_map and rec.id not in pending_channels:
                    pending_channels[rec.id] = rec
            elif isinstance(rec, Message):
                cid = chan_map.get(rec.channel_id)
                if cid is None:
                    ch = pending_channels.pop(rec.channel_id, None)
                    if ch is None:
                        continue
                    cid = w.register_channel(
                        ch.topic, ch.message_encoding, schema_map.get(ch.schema_id, 0), ch.metadata
                    )
                    chan_map[rec.channel_id] = cid
                    rep.channels += 1
                w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                if rep.messages == 0:
                    rep.first_ns = rep.last_ns = rec.log_time
                rep.first_ns = min(rep.first_ns, rec.log_time)
                rep.last_ns = max(rep.last_ns, rec.log_time)
                rep.messages += 1
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, dict(rec.metadata))
                rep.metadata += 1
            elif isinstance(rec, Attachment):
                w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                rep.attachments += 1
        w.add_metadata(
            "cp_hybrid.recovered",
            {
                "source": str(src),
                "good_bytes": str(res.good_bytes),
                "file_bytes": str(res.file_bytes),
                "error": res.error,
            },
        )
        w.finish()
    rep.good_bytes, rep.file_bytes, rep.complete, rep.error = res.good_bytes, res.file_bytes, res.complete, res.error
    return rep
