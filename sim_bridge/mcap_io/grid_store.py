"""Each grid stored once in MCAP: cells in the Foxglove channel, the rest on the raw channel.

A grid message (FusedGrid, UncertaintyMap, TruthGrid) used to be written twice: the wire
bytes on ``cp/<s>/grid/<r>`` and a foxglove.Grid JSON copy on ``viz/<s>/grid/<r>``. Now:

* the visual channel is a **protobuf** ``foxglove.Grid`` (foxglove-sdk's own schema and
  encoder) holding the cells uncompressed, as raw bytes. MCAP's zstd chunks compress them
  about as well as the wire's zstd does, and any Foxglove or Lichtblick shows them. (A JSON
  foxglove.Grid would need base64, which defeats the chunk compression: 2x the bytes.)
* the raw channel keeps the wire message with its ``grid.data`` string emptied (the
  *envelope*: header, layout, encoding, a few hundred bytes).

Reading joins them back (``GridJoiner``, used by ``reader.iter_messages``): the envelope's
data is refilled from the visual message written just before it, packed as the envelope's
``encoding`` says. The writer only splits a message when that refill gives back the exact
payload it received (same zstd frame, same JSON spelling); otherwise it stores the payload
whole, as before, so nothing is ever lost or altered.
"""

from __future__ import annotations

import base64
import json
from functools import cache

import zstandard

from cp_schemas import grids, models

PROTOBUF = "protobuf"
META_CELLS_TOPIC = "cp.grid_cells_topic"
"""Raw-channel metadata: the visual topic whose messages hold this channel's grid cells."""
_EMPTY_DATA = b'"data":""'


@cache
def schema_bytes() -> bytes:
    """foxglove.Grid's protobuf FileDescriptorSet, as foxglove-sdk ships it."""
    import foxglove.messages as fm

    return bytes(fm.Grid.get_schema().data)


@cache
def _grid_class():
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet()
    fds.ParseFromString(schema_bytes())
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.Grid"))


def visual_bytes(grid: models.FoxgloveGrid) -> bytes:
    """The protobuf foxglove.Grid of a wire grid: same layout, cells decompressed (quantised
    cells stay quantised: a ``probability_u8`` occupancy shows as 0..254)."""
    import foxglove.messages as fm

    nt = fm.PackedElementFieldNumericType
    kinds = {
        models.NumericType.UINT8: nt.Uint8,
        models.NumericType.INT8: nt.Int8,
        models.NumericType.UINT16: nt.Uint16,
        models.NumericType.INT16: nt.Int16,
        models.NumericType.UINT32: nt.Uint32,
        models.NumericType.INT32: nt.Int32,
        models.NumericType.FLOAT32: nt.Float32,
        models.NumericType.FLOAT64: nt.Float64,
    }
    p, q = grid.pose.position, grid.pose.orientation
    return fm.Grid(
        timestamp=fm.Timestamp(sec=grid.timestamp.sec, nsec=grid.timestamp.nsec),
        frame_id=grid.frame_id,
        pose=fm.Pose(position=fm.Vector3(x=p.x, y=p.y, z=p.z), orientation=fm.Quaternion(x=q.x, y=q.y, z=q.z, w=q.w)),
        column_count=grid.column_count,
        cell_size=fm.Vector2(x=grid.cell_size.x, y=grid.cell_size.y),
        row_stride=grid.row_stride,
        cell_stride=grid.cell_stride,
        fields=[
            fm.PackedElementField(name=f.name, offset=f.offset, type=kinds.get(f.type, nt.Unknown)) for f in grid.fields
        ],
        data=grid.raw(),
    ).encode()


def cells_of_visual(data: bytes) -> bytes:
    """The cells of a protobuf foxglove.Grid message."""
    msg = _grid_class()()
    msg.ParseFromString(data)
    return bytes(msg.data)


def _pack(cells: bytes, encoding: dict) -> bytes:
    if encoding.get("compression", "none") == "zstd":
        cells = zstandard.ZstdCompressor(level=grids.ZSTD_LEVEL).compress(cells)
    return base64.b64encode(cells)


def split(payload: bytes, grid: models.FoxgloveGrid) -> bytes | None:
    """The envelope of ``payload`` (its data string emptied), or None when refilling it would
    not give back ``payload`` byte for byte."""
    b64 = grid.data.encode("ascii")
    at = payload.find(b'"data":"' + b64 + b'"')
    if at < 0 or payload.count(b64) != 1:
        return None
    envelope = payload[:at] + _EMPTY_DATA + payload[at + len(b64) + 9 :]
    if envelope.count(_EMPTY_DATA) != 1 or refill(envelope, grid.raw()) != payload:
        return None
    return envelope


def refill(envelope: bytes, cells: bytes) -> bytes:
    """The wire payload from an envelope and its cells (the inverse of ``split``)."""
    encoding = json.loads(envelope).get("grid", {}).get("encoding", {})
    at = envelope.index(_EMPTY_DATA) + len(_EMPTY_DATA) - 1
    return envelope[:at] + _pack(cells, encoding) + envelope[at:]


def is_envelope(payload: bytes) -> bool:
    return _EMPTY_DATA in payload


class GridJoiner:
    """Refills grid envelopes while a log is read in order: ``visual(topic, data)`` for each
    protobuf grid message, ``raw(cells_topic, payload)`` for each raw grid message."""

    def __init__(self) -> None:
        self._last: dict[str, bytes] = {}

    def visual(self, topic: str, data: bytes) -> None:
        self._last[topic] = bytes(data)

    def raw(self, cells_topic: str, payload: bytes) -> bytes:
        if not is_envelope(payload):
            return payload
        data = self._last.pop(cells_topic, None)
        if data is None:
            return payload  # the visual message was lost (damaged file): the envelope stays as is
        return refill(payload, cells_of_visual(data))
