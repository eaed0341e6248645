"""Uniform access to who sent a message, when it was generated and its sequence number."""

from __future__ import annotations

from dataclasses import dataclass

from . import mapframe, models


@dataclass(frozen=True, slots=True)
class Meta:
    sender: str
    seq: int | None
    generation_ns: int | None  # None: the message carries no stamp (the retained map frame)


def meta_of(msg: models.Strict) -> Meta:
    """Sender, sequence number and generation stamp of any message a ``cp/...`` key carries
    (every model of ``keys.KIND_MODEL``); TypeError for anything else."""
    if isinstance(msg, models.CPM):
        h = msg.header
        return Meta(str(h.station_id), h.seq, h.generation_time_ns)
    if isinstance(msg, (models.FusedGrid, models.UncertaintyMap, models.ReliabilityReport)):
        return Meta(f"fusion:{msg.header.region}", msg.header.seq, msg.header.generation_time_ns)
    if isinstance(msg, models.AgentView):
        return Meta(f"sim->{msg.station_id}", None, msg.time_ns)
    if isinstance(msg, (models.GroundTruth, models.TruthGrid, models.Clock)):
        return Meta("sim", msg.step, msg.time_ns)
    if isinstance(msg, mapframe.MapFrame):  # retained and re-published as is: no stamp, no sequence
        return Meta(f"map:{msg.origin_source}", None, None)
    raise TypeError(f"not a wire model: {type(msg).__name__}")
