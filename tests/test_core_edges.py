"""The core at the grid's edges: agents partly or wholly outside the region."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from cp_fusion_server.core.pipeline import AgentInput, FusionCore
from cp_fusion_server.presets import paper_config
from cp_schemas.geometry.grid import GridSpec

POSITIONS = [(0, 0), (0, -60), (0, -120), (45, 45), (200, 0), (-49, 10), (0, 55), (-70, -70)]


@pytest.mark.parametrize("mode", ["reset", "predict"])
def test_agents_outside_the_region_never_break_a_step(mode):
    spec = GridSpec.from_region(-50, -50, 50, 50, 0.5)
    for combo in itertools.combinations(POSITIONS, 3):
        core = FusionCore(paper_config(grid=spec, tracking_mode=mode))
        agents = [
            AgentInput(
                station_id=i + 1, t_ns=0, x=x, y=y, yaw=0.0, objects=np.array([[x + 5, y, 0, 0, 0, 4.5, 1.8, 1.0]])
            )
            for i, (x, y) in enumerate(combo)
        ]
        for k in range(2):
            out = core.step(k * 100_000_000, agents)
            assert out.probability.shape == spec.shape
        inside = [p for p in combo if max(abs(p[0]), abs(p[1])) <= 100]
        if not inside:
            assert np.all(out.probability == 0.5)
