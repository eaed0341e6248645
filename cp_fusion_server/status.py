"""cp-fusion's status line (logged every ``run.status_every_s`` and at the end)."""

from __future__ import annotations

from typing import Any

import numpy as np


def status_line(server: Any) -> str:
    """``server``: a ``server.FusionServer`` (not imported: it imports this module)."""
    h = server.health
    ages = [a for st in server.agents.values() for a in st.ages_ms[-50:]]
    return (
        f"steps={server.steps} agents={sorted(server.agents)} gone={sorted(server.gone)} "
        f"received={h.received} rejected={sum(h.rejected.values())} dropped={server.cpms.overflow} "
        f"stale={h.stale} evicted={h.evicted} dup={h.duplicates} dup_source={h.duplicate_source} "
        f"ooo={h.out_of_order} superseded={h.superseded} "
        f"age_p50={np.median(ages) if ages else float('nan'):.0f}ms "
        f"step_p50={np.median(server.step_ms) if server.step_ms else float('nan'):.1f}ms"
        + (server.view_workers.describe() if server.view_workers is not None else "")
    )
