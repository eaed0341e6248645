"""FoV and geometry of the fusion core: known answers on synthetic scenes."""

import math

import numpy as np
import pytest

from cp_bench.references import reference_fov
from cp_bench.scenes import synthetic_scene
from cp_fusion_server.core import (
    INVISIBLE,
    VISIBLE_FREE,
    VISIBLE_OCCUPIED,
    GridSpec,
    Sensor,
    box_cells,
    compute_view,
    rasterize_boxes,
)


def test_grid_helpers_follow_the_layout_convention():
    spec = GridSpec.from_region(-10.0, 5.0, 10.0, 15.0, 0.5)
    assert spec.shape == (20, 40)
    r, c = spec.world_to_cell(-9.9, 5.1)
    assert (int(r), int(c)) == (0, 0)
    r, c = spec.world_to_cell(9.9, 14.9)
    assert (int(r), int(c)) == (19, 39)
    xs, ys = spec.cell_centres()
    assert xs[0] == pytest.approx(-9.75) and ys[-1] == pytest.approx(14.75)
    x, y = spec.cell_centre(3, 7)
    assert spec.world_to_cell(x, y) == (3, 7)


def test_rasterized_box_has_its_area_and_rotation_is_handled():
    spec = GridSpec.from_region(0, 0, 40, 40, 0.1)
    for yaw in (0.0, 0.3, math.pi / 2, 2.0):
        g = rasterize_boxes(spec, np.array([[20.03, 19.97, yaw, 4.5, 1.8]]))
        assert g.sum() * 0.01 == pytest.approx(4.5 * 1.8, rel=0.03)
    # dilation grows each side by the margin
    g = rasterize_boxes(spec, np.array([[20.03, 19.97, 0.0, 4.0, 2.0]]), margin=0.5)
    assert g.sum() * 0.01 == pytest.approx(5.0 * 3.0, rel=0.03)
    rows, cols, idx = box_cells(spec, np.array([[20.03, 19.97, 0.0, 4.0, 2.0], [50, 50, 0, 1, 1]]))
    assert set(idx.tolist()) == {0}  # the second box is off the grid


def _one_box_view(**kw):
    spec = GridSpec.from_region(-30, -30, 30, 30, 0.5)
    box = np.array([[10.1, 0.1, 0.0, 2.0, 2.0]])  # x 9.1..11.1, y -0.9..1.1
    view = compute_view(spec, 1, np.array([0.1, 0.1, 0.0]), [Sensor(2 * math.pi, 20.0)], box, **kw)
    return spec, view.full_labels(spec)


def test_one_agent_one_box_gives_occupied_footprint_and_shadow():
    spec, lab = _one_box_view()

    def at(x, y):
        r, c = spec.world_to_cell(x, y)
        return lab[int(r), int(c)]

    # the footprint is occupied, near face and far half alike
    fp = rasterize_boxes(spec, np.array([[10.1, 0.1, 0.0, 2.0, 2.0]]))
    assert np.all(lab[fp] == VISIBLE_OCCUPIED)
    assert np.count_nonzero(lab == VISIBLE_OCCUPIED) == fp.sum()
    # in front of the box: free; behind it (shadow): invisible; beside it: free
    assert at(5.0, 0.1) == VISIBLE_FREE
    assert at(14.0, 0.1) == INVISIBLE and at(19.0, 0.3) == INVISIBLE
    assert at(14.0, 5.0) == VISIBLE_FREE
    # beyond range: invisible; other side: free
    assert at(-21.0, 0.0) == INVISIBLE and at(-15.0, 0.0) == VISIBLE_FREE
    # the shadow is the wedge behind the box: its angular width seen at 19 m matches
    r, _ = spec.world_to_cell(0, np.arange(-5, 5, 0.5) + 0.25)
    _, c = spec.world_to_cell(19.0, 0.0)
    col = lab[r, int(c)]
    shadow_width = np.count_nonzero(col == INVISIBLE) * 0.5
    # wedge spanned by the box's corners as seen from the sensor, evaluated at x = 19 m
    expected = 19.0 * (1.1 - 0.1) / 9.0 + 19.0 * (0.1 + 0.9) / 9.0
    assert shadow_width == pytest.approx(expected, abs=1.01)


def test_the_agent_own_footprint_is_occupied_in_its_labels():
    spec, lab = _one_box_view(ego_size=(4.0, 2.0))
    r, c = spec.world_to_cell(0.1, 0.1)
    assert lab[int(r), int(c)] == VISIBLE_OCCUPIED


def test_sector_sensor_with_mounting_sees_only_its_cone():
    spec = GridSpec.from_region(-30, -30, 30, 30, 0.5)
    # rear camera: mounted at the back, yaw π, 90° wide
    s = Sensor(math.pi / 2, 20.0, mount_x=-2.0, mount_y=0.0, mount_yaw=math.pi)
    view = compute_view(spec, 1, np.array([0.1, 0.1, math.pi / 2]), [s], np.zeros((0, 5)))
    lab = view.full_labels(spec)

    # vehicle heading +y, so the camera looks toward −y from (0.1, −1.9)
    def at(x, y):
        r, c = spec.world_to_cell(x, y)
        return lab[int(r), int(c)]

    assert at(0.1, -10.0) == VISIBLE_FREE
    assert at(0.1, 10.0) == INVISIBLE
    assert at(10.0, -3.0) == INVISIBLE  # outside the ±45° cone
    area = np.count_nonzero(lab) * 0.25
    assert area == pytest.approx(math.pi * 20**2 / 4, rel=0.05)


def test_static_occluder_casts_a_shadow_and_stays_invisible():
    spec = GridSpec.from_region(-30, -30, 30, 30, 0.5)
    static = np.zeros(spec.shape, dtype=bool)
    r, c = spec.world_to_cell(8.0, 0.0)
    static[int(r) - 10 : int(r) + 10, int(c) : int(c) + 2] = True  # a wall at x≈8, |y| < 5
    view = compute_view(
        spec, 1, np.array([0.1, 0.1, 0.0]), [Sensor(2 * math.pi, 20.0)], np.zeros((0, 5)), static=static
    )
    lab = view.full_labels(spec)
    assert np.all(lab[static] == INVISIBLE)
    rr, cc = spec.world_to_cell(12.0, 0.0)
    assert lab[int(rr), int(cc)] == INVISIBLE
    rr, cc = spec.world_to_cell(5.0, 0.0)
    assert lab[int(rr), int(cc)] == VISIBLE_FREE


def test_fov_agrees_with_a_per_ray_bresenham_reference():
    spec = GridSpec(origin_x=0.0, origin_y=0.0, resolution=0.2, width=300, height=300)
    agent = synthetic_scene(spec, 1, sensor_range=25.0, seed=3)[0]
    boxes = agent.objects[:, [0, 1, 4, 5, 6]]
    ref = reference_fov(spec, agent.x, agent.y, 25.0, boxes)
    view = compute_view(spec, 1, np.array([agent.x, agent.y, agent.yaw]), [Sensor(2 * math.pi, 25.0)], boxes)
    lab = view.full_labels(spec)
    # compare the free space: the core also marks claimed (possibly hidden) footprints occupied
    union = (ref == VISIBLE_FREE) | (lab == VISIBLE_FREE)
    both = (ref == VISIBLE_FREE) & (lab == VISIBLE_FREE)
    assert both.sum() / union.sum() > 0.95


def test_grid_spec_positional_and_keyword_agree_and_is_hashable():
    a = GridSpec(0.0, 1.0, 0.2, 10, 20)
    b = GridSpec(origin_x=0.0, origin_y=1.0, resolution=0.2, width=10, height=20)
    assert a == b and hash(a) == hash(b) and a.shape == (20, 10)
    with pytest.raises(ValueError):
        GridSpec(0.0, 0.0, -1.0, 10, 10)


def test_static_map_may_be_uint8_like_rasterize_polygons_output():
    spec = GridSpec.from_region(-30, -30, 30, 30, 0.5)
    wall = np.zeros(spec.shape, dtype=np.uint8)
    r, c = spec.world_to_cell(8.0, 0.0)
    wall[int(r) - 10 : int(r) + 10, int(c) : int(c) + 2] = 1
    args = (spec, 1, np.array([0.1, 0.1, 0.0]), [Sensor(2 * math.pi, 20.0)], np.zeros((0, 5)))
    a = compute_view(*args, static=wall).full_labels(spec)
    b = compute_view(*args, static=wall.astype(bool)).full_labels(spec)
    assert np.array_equal(a, b) and np.all(a[wall > 0] == INVISIBLE)
