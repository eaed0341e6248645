"""PNG plots of an evaluation (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from .metrics import METRICS

__all__ = ["plot_metrics_vs_noise", "plot_coverage_over_time", "plot_snapshot", "write_all"]

LABELS = {"ego": "Ego only", "cp3": "CP (3 agents)", "cp6": "CP (6 agents)"}
TITLES = {
    "fov": "FoV coverage",
    "occ_recall": "Occ. recall",
    "occ_precision": "Occ. precision",
    "unocc_recall": "Unocc. recall",
    "unocc_precision": "Unocc. precision",
}


def plot_metrics_vs_noise(table: dict, path: Path, title: str = "") -> None:
    fig, axes = plt.subplots(1, len(METRICS), figsize=(4 * len(METRICS), 3.4))
    for ax, m in zip(axes, METRICS):
        for cfg, by_noise in table.items():
            xs = sorted(by_noise, key=float)
            ax.plot([float(x) for x in xs], [by_noise[x][m] for x in xs], marker="o", label=LABELS.get(cfg, cfg))
        ax.set_title(TITLES[m])
        ax.set_xlabel("localization noise σ (m)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_coverage_over_time(series: list[dict], path: Path, noise: float, ego: int) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.4))
    for r in series:
        if r["noise"] == noise and r["ego"] == ego:
            ax.plot(r["_series"]["t"], r["_series"]["fov"], label=LABELS.get(r["config"], r["config"]))
    ax.set_xlabel("simulation time (s)")
    ax.set_ylabel("FoV coverage of the AOI")
    ax.set_ylim(0, 1)
    ax.set_title(f"Coverage over time, ego station {ego}, σ = {noise:g} m (frames of presence)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_snapshot(snap: dict, path: Path, config: str, extent: tuple[float, float, float, float]) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.6))
    aoi = snap["aoi"]
    gt = np.where(snap["truth"], 1.0, np.where(aoi, 0.0, 0.5))
    kw = dict(origin="lower", extent=(extent[0], extent[2], extent[1], extent[3]), interpolation="nearest")
    axes[0].imshow(gt, cmap="gray_r", vmin=0, vmax=1, **kw)
    axes[0].set_title("ground truth (black occupied, white AOI free)")
    axes[1].imshow(snap["prob"], cmap="gray_r", vmin=0, vmax=1, **kw)
    axes[1].contour(
        np.asarray(aoi, float),
        levels=[0.5],
        colors="tab:blue",
        linewidths=0.4,
        **{k: kw[k] for k in ("origin", "extent")},
    )
    axes[1].set_title("fused P(occupied) (grey = 0.5)")
    im = axes[2].imshow(snap["uncertainty"], cmap="magma", vmin=0, vmax=1, **kw)
    axes[2].set_title("uncertainty 1 − 2|p − 0.5|")
    fig.colorbar(im, ax=axes[2], fraction=0.046)
    for ax in axes:
        for x, y in np.asarray(snap["poses"])[:, :2]:
            ax.plot(x, y, "o", ms=4, mfc="none", mec="tab:red")
        ax.set_xlabel("x (m)")
    axes[0].set_ylabel("y (m)")
    fig.suptitle(f"{LABELS.get(config, config)} — stations {snap['stations']} at t = {snap['t_s']:.1f} s")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_all(res: dict, out: Path, extent: tuple[float, float, float, float]) -> list[Path]:
    files = []
    for v, d in res["variants"].items():
        p = out / ("metrics_vs_noise.png" if v == "baseline" else f"metrics_vs_noise_{v.replace('+', '_')}.png")
        plot_metrics_vs_noise(d["table"], p, title=f"{v}: {d['description']}")
        files.append(p)
    series = res.get("_series", [])
    if series:
        noise = res["params"]["noises"][0]
        ego = res["params"]["egos"][0]
        p = out / "coverage_over_time.png"
        plot_coverage_over_time(series, p, noise, ego)
        files.append(p)
    for cfg, snap in res.get("_snapshots", {}).items():
        p = out / f"snapshot_{cfg}.png"
        plot_snapshot(snap, p, cfg, extent)
        files.append(p)
    return files
