"""Recompute a recorded fusion run from its log, step by step, with a fresh core.

Every fused grid names the exact CPMs it used (``header.inputs``) and every reliability
report carries the server's configuration, so the recomputation does not depend on the
network timing of the original run: same config, seed and inputs give the same grid.
The caller supplies the log's messages in order (I/O stays at the edge).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from cp_schemas import grids, models

from . import adapters
from .core.pipeline import FusionCore


@dataclass
class ReproduceResult:
    grids: int = 0
    identical: int = 0
    max_abs_diff: float = 0.0
    missing_inputs: int = 0
    config: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.grids > 0 and self.identical == self.grids


def reproduce(messages: Iterable[tuple[str, models.Strict]], region: str = "main") -> ReproduceResult:
    """Redo every recorded step of ``region``; compare the recomputed occupancy with the log's."""
    from .config import ServerConfig
    from .recorded_config import from_recorded

    cpms: dict[tuple[int, int, int], models.CPM] = {}
    sensors: dict[tuple[int, int, int], list[models.SensorInfo]] = {}
    last_sensors: dict[int, list[models.SensorInfo]] = {}
    recorded: list[models.FusedGrid] = []
    first_truth: models.GroundTruth | None = None
    config: ServerConfig | None = None
    for _key, m in messages:
        if isinstance(m, models.CPM):
            k = (m.header.station_id, m.header.seq, m.header.generation_time_ns)
            cpms[k] = m
            if m.sensors:
                last_sensors[m.header.station_id] = m.sensors
            sensors[k] = last_sensors.get(m.header.station_id, [])
        elif isinstance(m, models.FusedGrid) and m.header.region == region:
            recorded.append(m)
        elif isinstance(m, models.ReliabilityReport) and config is None and m.config_json:
            config = from_recorded(m.config_json)  # either layout
        elif isinstance(m, models.GroundTruth) and first_truth is None:
            first_truth = m
    res = ReproduceResult()
    if config is None:
        raise ValueError("the log holds no reliability report with the server's configuration")
    res.config = config.model_dump()
    from .options import file_static_map

    fusion = config.fusion_config()
    static = file_static_map(config.region.static_map, config.region.static_map_sha256, fusion.grid)
    if config.region.static_map == "truth":
        if first_truth is None:
            raise ValueError("the server used the ground truth's occluders, but the log holds no ground truth")
        static = adapters.static_map(fusion.grid, first_truth.occluders)
    core = FusionCore(fusion, static_occluders=static)
    for g in sorted(recorded, key=lambda g: g.header.seq):
        inputs = []
        for ref in g.header.inputs:
            k = (ref.station_id, ref.seq, ref.generation_time_ns)
            c = cpms.get(k)
            if c is None:
                res.missing_inputs += 1
                continue
            inputs.append(adapters.agent_input(c, sensors.get(k)))
        out = core.step(g.header.generation_time_ns, inputs)
        # compare the cells as stored: the recomputed grid quantised as the log's was
        quantization = g.grid.encoding.quantization
        mine = grids.quantize(out.probability.astype(np.float32), quantization)
        theirs = grids.stored_array(g.grid, "occupancy")
        res.grids += 1
        if mine.shape != theirs.shape:
            res.max_abs_diff = float("inf")
            continue
        diff = grids.dequantize(mine, quantization) - grids.dequantize(theirs, quantization)
        d = float(np.max(np.abs(diff))) if mine.size else 0.0
        res.max_abs_diff = max(res.max_abs_diff, d)
        res.identical += int(np.array_equal(mine, theirs))
    return res
