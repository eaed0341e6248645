"""cp-demo's report: the run's summary (JSON and printed) and its picture.

Kept apart from the process orchestration in ``sim_bridge.demo``: these read only what the run
tallied (the bus traffic counted and the frames scored) and the files it wrote.
"""

from __future__ import annotations

import argparse
import collections
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cp_schemas import grids, models


@dataclass
class Tally:
    cpm: collections.Counter = field(default_factory=collections.Counter)
    rejected: collections.Counter = field(default_factory=collections.Counter)
    grids: int = 0
    frames: list[dict] = field(default_factory=list)
    last_rel: models.ReliabilityReport | None = None
    # (grid, truth, uncertainty, reliability) of the last scored frame
    shown: (
        tuple[models.FusedGrid, models.GroundTruth, models.UncertaintyMap | None, models.ReliabilityReport | None]
        | None
    ) = None
    agents_seen: set[int] = field(default_factory=set)


def summary(tally: Tally, out_dir: Path, args: argparse.Namespace, alive_at_end: list[str], failed: str | None) -> dict:
    """What summary.json holds: counts, rejections by cause, mean scores, the recording's size."""
    frames = tally.frames

    def mean(k: str) -> float:
        v = np.array([f[k] for f in frames], dtype=float)
        v = v[np.isfinite(v)]
        return float(v.mean()) if len(v) else float("nan")

    rel = tally.shown[3] if tally.shown else tally.last_rel
    final = tally.last_rel
    out = {
        "ok": failed is None,
        "out": str(out_dir),
        "duration_s": args.duration,
        "agents_seen": len(tally.agents_seen),
        "cpm_per_agent": dict(sorted(tally.cpm.items())),
        "cpm_total": sum(tally.cpm.values()),
        "rejected_at_observer": dict(tally.rejected),
        "rejected_at_fusion": dict(final.inputs.rejected) if final else {},
        "stale_at_fusion": final.inputs.stale if final else 0,
        "grids": tally.grids,
        "scored_frames": len(frames),
        "fov_coverage": mean("fov"),
        "occ_recall": mean("occ_recall"),
        "occ_precision": mean("occ_precision"),
        "unocc_recall": mean("unocc_recall"),
        "unocc_precision": mean("unocc_precision"),
        "uncertain_fraction": rel.uncertain_fraction if rel else float("nan"),
        "fusion_step_ms": rel.timings_ms.get("total", float("nan")) * 1.0 if rel else float("nan"),
        "reliability_flags": {a.station_id: a.summary for a in rel.agents} if rel else {},
        "mcap": None if args.no_record else str(out_dir / "run.mcap"),
    }
    if not args.no_record and (out_dir / "run.mcap").exists():
        try:
            from sim_bridge.mcap_io import reader

            out["mcap_messages"] = reader.info(out_dir / "run.mcap").messages
        except Exception as err:
            out["mcap_error"] = str(err)
    return out


def print_summary(s: dict, scene_name: str) -> None:
    print("\n== cp-demo summary ==")
    print(f"run folder:         {s['out']}")
    print(f"agents seen:        {s['agents_seen']}  (CPMs per agent: {s['cpm_per_agent']})")
    print(f"messages:           {s['cpm_total']} CPMs, {s['grids']} fused grids")
    print(
        f"rejected:           {sum(s['rejected_at_fusion'].values())} at fusion, "
        f"{sum(s['rejected_at_observer'].values())} at observer; stale agent-steps {s['stale_at_fusion']}"
    )
    print(
        f"FoV coverage:       {s['fov_coverage']:.3f} of the {scene_name} region's road surface (mean over "
        f"{s['scored_frames']} frames)"
    )
    print(f"occupied:           recall {s['occ_recall']:.3f}  precision {s['occ_precision']:.3f}")
    print(f"unoccupied:         recall {s['unocc_recall']:.3f}  precision {s['unocc_precision']:.3f}")
    print(f"uncertain cells:    {s['uncertain_fraction']:.3f} of the grid; fusion step {s['fusion_step_ms']:.1f} ms")
    if s.get("mcap"):
        print(f"recording:          {s['mcap']} ({s.get('mcap_messages', '?')} messages)")


def picture(tally: Tally, out_dir: Path, t_s: float) -> Path:
    """OUT/demo.png: ground truth | fused grid | uncertainty map of the last scored frame (at ``t_s``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cp_schemas.grids import spec_of_grid
    from sim_bridge.world.truth import occluder_grid, truth_grid, vehicles_from_truth

    assert tally.shown is not None  # the run draws only when a frame was scored
    g, gt, unc_msg, _ = tally.shown
    prob = grids.array_from_grid(g.grid, "occupancy")
    spec = spec_of_grid(g.grid)
    ext = (spec.extent[0], spec.extent[2], spec.extent[1], spec.extent[3])
    fig, axes = plt.subplots(1, 3, figsize=(18, 6.4))
    img = np.full(spec.shape + (3,), 1.0)
    if gt is not None:
        buildings = occluder_grid([np.asarray(o.xy(), dtype=float) for o in gt.occluders], spec)
        img[buildings.astype(bool)] = (0.75, 0.75, 0.75)
        img[truth_grid(vehicles_from_truth(gt), spec).astype(bool)] = (0.0, 0.0, 0.0)
    axes[0].imshow(img, origin="lower", extent=ext)
    axes[0].set_title("ground truth (vehicles black, buildings grey)")
    axes[1].imshow(1.0 - prob, origin="lower", extent=ext, cmap="gray", vmin=0, vmax=1)
    axes[1].set_title("fused occupancy grid (dark = occupied, grey = unknown)")
    if unc_msg is not None:
        unc = grids.array_from_grid(unc_msg.grid, "uncertain")
        axes[2].imshow(unc, origin="lower", extent=ext, cmap="Reds", vmin=0, vmax=1)
        axes[2].set_title(f"uncertainty map (|p-0.5| < {unc_msg.band:g}): {unc_msg.uncertain_fraction:.2f} of the grid")
    if gt is not None:
        for v in gt.vehicles:
            if v.connected:
                for ax in axes:
                    ax.plot(v.x, v.y, "o", ms=7, mfc="none", mec="tab:blue", mew=2)
                    ax.annotate(
                        str(v.station_id),
                        (v.x, v.y),
                        xytext=(5, 5),
                        textcoords="offset points",
                        color="tab:blue",
                        fontsize=9,
                    )
    for ax in axes:
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    f = tally.frames
    if f:
        fig.suptitle(
            f"cp-demo: {len(tally.agents_seen)} agents, t = {t_s:.1f} s; "
            f"FoV {f[-1]['fov']:.2f}, occupied recall {f[-1]['occ_recall']:.2f}, "
            f"precision {f[-1]['occ_precision']:.2f}"
        )
    fig.tight_layout()
    png = out_dir / "demo.png"
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return png
