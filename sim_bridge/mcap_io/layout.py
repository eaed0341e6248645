"""A Foxglove layout for cp-hybrid logs, built with foxglove-sdk's layout types.

Three 3D panels side by side, all in the ``map`` frame, top-down: the fused occupancy grid
with the agents (blue, with their perceived objects in orange) and the true vehicles (grey,
connected ones green); the uncertainty map with the agents; the ground-truth grid with the
true vehicles. Below them a plot of the fusion server's uncertain fraction and FoV coverage.
Topic names depend on the scenario and region, so the layout is generated for them
(``cp-log layout``); ``docs/foxglove-layout.json`` is the one for the demo (roundabout, main).
"""

from __future__ import annotations

import foxglove.layouts as fl

# Value ranges of the grids' single fields (see cp_schemas.grids): occupancy as stored by the
# default encoding (uint8 q = 254 p) or float32 probability, masks 0/1.
OCCUPANCY_U8_MAX = 254.0


def _grid(max_value: float) -> fl.BaseRendererGridTopicSettings:
    return fl.BaseRendererGridTopicSettings(
        visible=True,
        color_mode="gradient",
        gradient=("#ffffffff", "#000000ff"),
        min_value=0.0,
        max_value=max_value,
        frame_locked=True,
    )


def _scene() -> fl.BaseRendererSceneUpdateTopicSettings:
    return fl.BaseRendererSceneUpdateTopicSettings(visible=True)


def _panel(title: str, topics: dict) -> fl.ThreeDeePanel:
    return fl.ThreeDeePanel(
        title=title,
        config=fl.ThreeDeeConfig(
            follow_tf="map",
            camera_state=fl.ThreeDeeCameraState(
                perspective=False, distance=220.0, phi=0.0, target_offset=(0.0, 0.0, 0.0), theta_offset=0.0
            ),
            topics=topics,
        ),
    )


def cp_layout(scenario: str = "roundabout", region: str = "main", float32_grid: bool = False) -> fl.Layout:
    """The layout for one scenario's log; ``float32_grid`` for ``--grid-encoding float32``."""
    viz = f"viz/{scenario}"
    occupancy_max = 1.0 if float32_grid else OCCUPANCY_U8_MAX
    fused = _panel(
        f"fused occupancy ({region})",
        {f"{viz}/grid/{region}": _grid(occupancy_max), f"{viz}/agents": _scene(), f"{viz}/truth": _scene()},
    )
    uncertain = _panel(
        f"uncertain cells ({region})", {f"{viz}/uncertainty/{region}": _grid(1.0), f"{viz}/agents": _scene()}
    )
    truth = _panel("ground truth", {f"{viz}/truthgrid": _grid(1.0), f"{viz}/truth": _scene()})
    report = f"cp/{scenario}/reliability/{region}"
    plot = fl.PlotPanel(
        title="fusion health",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f'"{report}".uncertain_fraction', label="uncertain fraction"),
                fl.PlotSeries(value=f'"{report}".fov_coverage', label="FoV coverage"),
            ]
        ),
    )
    views = fl.SplitContainer(
        direction="row",
        items=[fl.SplitItem(content=fused), fl.SplitItem(content=uncertain), fl.SplitItem(content=truth)],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="column",
            items=[fl.SplitItem(proportion=3, content=views), fl.SplitItem(proportion=1, content=plot)],
        )
    )
