"""Who sent each recorded message, and its signature: the ``cp/_attribution`` channel.

MCAP gives a message no room beyond its channel, stamps and bytes, so ``cp-record`` writes an
``Attribution`` record on ``cp/_attribution`` just after a raw message when

* the message came with an attachment (a signature, ``cp_schemas.signing``): one record per
  signed message, holding the attachment and, when the recorder was given ``--trust-key``, the
  verdict it reached live; or
* its session (``Received.source``) differs from the last one recorded for its key in this
  file (the first message of a key with a known source included): a message's source is that of
  the latest record of its key before it ('' before any), so a steady stream costs one record per
  key per file, and a message written with no source and no attachment (a converted or synthetic
  log) costs none.

``cp-log verify`` reads them back (``Attributed``) and checks each signature itself.
"""

from __future__ import annotations

import base64
import binascii
import logging
from collections.abc import Iterator
from dataclasses import dataclass

from pydantic import BaseModel, Field

log = logging.getLogger("cp-log")

TOPIC = "cp/_attribution"
KIND = "attribution"
SCHEMA_NAME = "cp_hybrid.Attribution"


class Attribution(BaseModel):
    """The sender and signature of the raw message written just before this record."""

    key: str = Field(description="the key (raw channel) of the message it belongs to")
    log_time_ns: int = Field(ge=0, description="that message's log time (its receive time)")
    source: str = Field("", description="the sending session's ZenohId, as its source info claims")
    attachment_b64: str = Field("", description="the message's attachment (its signature), base64")
    status: str = Field("", description="verified/unsigned/bad_signature as the recorder saw it ('' unchecked)")


class SourceLog:
    """The recorder's side: which messages need a record."""

    def __init__(self) -> None:
        self._last: dict[str, str] = {}

    def reset(self) -> None:
        """A new file: every key's next message names its source again."""
        self._last.clear()

    def record_for(
        self, key: str, log_time_ns: int, source: str, attachment: bytes | None, status: str = ""
    ) -> Attribution | None:
        if not attachment and self._last.get(key, "") == source:  # nothing known: no record
            return None
        self._last[key] = source
        b64 = base64.b64encode(attachment).decode() if attachment else ""
        return Attribution(key=key, log_time_ns=log_time_ns, source=source, attachment_b64=b64, status=status)


@dataclass
class Attributed:
    """One raw message with what the log says about its sender."""

    key: str
    log_time_ns: int
    payload: bytes
    source: str
    attachment: bytes | None


def attributed(messages: Iterator[tuple[str, str, int, bytes]]) -> Iterator[Attributed]:
    """Pair raw messages with their attribution records. ``messages``: (kind, topic, log time,
    data) in file order, as ``reader.iter_messages`` gives them. A message is yielded when the
    next message has come (its record, if it has one, is written right after it)."""
    sources: dict[str, str] = {}
    pending: Attributed | None = None
    for kind, topic, log_time, data in messages:
        if kind == KIND:
            try:
                rec = Attribution.model_validate_json(data)
                att = base64.b64decode(rec.attachment_b64, validate=True) if rec.attachment_b64 else None
            except (ValueError, binascii.Error) as err:  # the message keeps no signature: unsigned
                log.warning("unreadable %s record at %d skipped (%s)", TOPIC, log_time, str(err).splitlines()[0])
                continue
            sources[rec.key] = rec.source
            if pending is not None and pending.key == rec.key and pending.log_time_ns == rec.log_time_ns:
                pending.source = rec.source
                pending.attachment = att
            continue
        if pending is not None:
            yield pending
            pending = None
        if kind == "raw":
            pending = Attributed(topic, log_time, data, sources.get(topic, ""), None)
    if pending is not None:
        yield pending
