"""Ground texture and road-marking geometry: dashes, strokes, zebras, kerbs, world anchoring."""

import dataclasses

import numpy as np
import pytest

from insmapper_ros.render.appearance import sample_scene_appearance
from insmapper_ros.render.noise import world_noise
from insmapper_ros.render.paint import (
    arc_length,
    crossing_axis,
    dash_pattern,
    dash_segments,
    offset_polyline,
)
from insmapper_ros.render.texture import rasterise_ground
from insmapper_ros.vector_map import Lane, PaintedLine, VectorMap

ASPHALT, KERB, SIDEWALK, VERGE = (80.0,) * 3, (190.0,) * 3, (150.0,) * 3, (70.0, 100.0, 50.0)
WHITE, YELLOW = (240.0,) * 3, (230.0, 180.0, 40.0)


def plain_style(**changes):
    """A scene appearance without noise, wear or shadows, so colours are known exactly."""
    base = sample_scene_appearance(np.random.default_rng(0))
    fields = dict(asphalt_rgb=np.array(ASPHALT), asphalt_variation=0.0, patch_amount=0.0,
                  grain=0.0, tyre_tracks=0.0, kerb_rgb=np.array(KERB), kerb_width_m=0.3,
                  sidewalk_rgb=np.array(SIDEWALK), sidewalk_width_m=2.0,
                  verge_rgb=np.array(VERGE), white_rgb=np.array(WHITE),
                  yellow_rgb=np.array(YELLOW), paint_width_m=0.15, paint_wear=0.0,
                  double_gap_m=0.15, zebra_bar_m=0.5, zebra_gap_m=0.7, crossing_lines=0.0,
                  shadow_strength=0.0)
    fields.update(changes)
    return dataclasses.replace(base, **fields)


def straight(y, x0=-60.0, x1=60.0, **kw):
    xs = np.linspace(x0, x1, 25)
    return PaintedLine(np.stack([xs, np.full_like(xs, y)], axis=1), **kw)


ROAD = np.array([[-60.0, -5.0], [60.0, -5.0], [60.0, 5.0], [-60.0, 5.0]])


def texel(texture, x, y):
    col, row = np.round(texture.map_to_pixel(np.array([[x, y]]))[0]).astype(int)
    return texture.image[row, col].astype(float)


def is_paint(rgb):
    return rgb.mean() > 150.0


def test_dash_segments_have_pattern_lengths_and_spacing():
    line = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 60.0]])  # bend at 40 m of arc length
    dashes = dash_segments(line, dash_m=3.0, gap_m=6.0, phase_m=1.0)
    lengths = [arc_length(d)[-1] for d in dashes]
    np.testing.assert_allclose(lengths, 3.0, atol=1e-9)  # 100 m line: no dash clipped here
    # Dash k starts at arc length 1 + 9 k; the one across the bend keeps its length.
    first_points = np.array([d[0] for d in dashes])
    expected = [[1.0 + 9 * k, 0.0] if 1.0 + 9 * k <= 40 else [40.0, 9 * k - 39.0]
                for k in range(len(dashes))]
    np.testing.assert_allclose(first_points, expected, atol=1e-9)
    assert len(dashes) == 11  # starts 1, 10, ..., 91 on a 100 m line


def test_dash_segments_clip_at_line_ends_and_reject_bad_patterns():
    dashes = dash_segments(np.array([[0.0, 0.0], [10.0, 0.0]]), 3.0, 6.0, phase_m=-1.5)
    np.testing.assert_allclose([arc_length(d)[-1] for d in dashes], [1.5, 2.5])  # 7.5 - 10
    with pytest.raises(ValueError, match='dash 0'):
        dash_segments(np.array([[0.0, 0.0], [1.0, 0.0]]), 0.0, 6.0, 0.0)


def test_offset_polyline_is_parallel_on_straights_and_mitred_at_corners():
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])  # left turn
    left = offset_polyline(line, 0.2)
    np.testing.assert_allclose(left[0], [0.0, 0.2])
    np.testing.assert_allclose(left[-1], [9.8, 10.0])
    np.testing.assert_allclose(left[1], [9.8, 0.2])  # mitre: 0.2 m from both legs
    right = offset_polyline(line, -0.2)
    np.testing.assert_allclose(right[1], [10.2, -0.2])


def test_dash_pattern_is_stable_per_line_and_varies():
    line = np.array([[3.0, 4.0], [50.0, 4.0]])
    assert dash_pattern(line, 7) == dash_pattern(line.copy(), 7)
    patterns = {dash_pattern(line + [0.0, dy], 7) for dy in range(20)}
    assert len(patterns) == 20
    for dash, gap, phase in patterns:
        assert 2.5 <= dash <= 3.5 and 5.0 <= gap <= 9.0 and 0.0 <= phase <= dash + gap
    assert dash_pattern(line, 7) != dash_pattern(line, 8)


def test_crossing_axis_follows_the_long_side():
    ring = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 12.0], [0.0, 12.0]])
    axis, start = crossing_axis(ring)
    assert abs(abs(axis[1]) - 1.0) < 1e-9
    assert start == pytest.approx(np.min(ring @ axis))


def test_world_noise_is_anchored_to_the_map():
    res = 0.05
    a = world_noise(np.array([10.0, -4.0]), (200, 300), res, 2.0, seed=5)
    b = world_noise(np.array([10.0 + 37 * res, -4.0 + 11 * res]), (200, 300), res, 2.0, seed=5)
    np.testing.assert_allclose(a[11:, 37:], b[:-11, :-37], atol=1e-5)
    assert a.min() >= -1.0 and a.max() <= 1.0 and a.std() > 0.1
    c = world_noise(np.array([10.0, -4.0]), (200, 300), res, 2.0, seed=6)
    assert not np.allclose(a, c)


def test_materials_by_zone_and_paint_on_the_texture():
    style = plain_style(double_gap_m=0.2)
    vm = VectorMap('t', dividers=(straight(-3.0), straight(0.0, color='yellow', double=True)),
                   drivable_areas=(ROAD,))
    texture = rasterise_ground(vm, np.array([0.0, 0.0]), 20.0, 0.05, style, scene_seed=1)
    np.testing.assert_allclose(texel(texture, 2.0, 2.5), ASPHALT, atol=1)
    np.testing.assert_allclose(texel(texture, 2.0, 5.15), KERB, atol=1)
    np.testing.assert_allclose(texel(texture, 2.0, -6.0), SIDEWALK, atol=1)
    np.testing.assert_allclose(texel(texture, 2.0, -9.0), VERGE, atol=1)
    np.testing.assert_allclose(texel(texture, 2.0, -3.0), WHITE, atol=2)
    # Double yellow: two strokes at +-(width + gap) / 2 = +-0.175 m, asphalt between them
    # (up to the anti-aliased fringe of the strokes).
    np.testing.assert_allclose(texel(texture, 2.0, 0.175), YELLOW, atol=2)
    np.testing.assert_allclose(texel(texture, 2.0, -0.175), YELLOW, atol=2)
    np.testing.assert_allclose(texel(texture, 2.0, 0.0), ASPHALT, atol=25)
    # Stroke width: paint texels across the white line ~ 0.15 m.
    ys = np.arange(-3.5, -2.5, 0.01)
    width_m = np.sum([is_paint(texel(texture, 2.0, y)) for y in ys]) * 0.01
    assert width_m == pytest.approx(0.15, abs=0.06)


def test_dashed_line_paints_about_a_third_with_3m_dashes():
    vm = VectorMap('t', dividers=(straight(0.0, style='dashed'),), drivable_areas=(ROAD,))
    texture = rasterise_ground(vm, np.array([0.0, 0.0]), 30.0, 0.05, plain_style(), 2)
    xs = np.arange(-29.0, 29.0, 0.05)
    painted = np.array([is_paint(texel(texture, x, 0.0)) for x in xs])
    dash, gap, _ = dash_pattern(vm.dividers[0].points, 2)
    assert painted.mean() == pytest.approx(dash / (dash + gap), abs=0.05)
    edges = np.flatnonzero(np.diff(painted.astype(int)))
    runs = np.diff(edges) * 0.05  # alternating dash and gap lengths, metres
    # Stroke ends are rounded by half the stroke width: dashes ~0.2 m longer, gaps shorter.
    assert np.all((np.abs(runs - dash) < 0.35) | (np.abs(runs - gap) < 0.35))


def test_zebra_stripes_alternate_inside_the_crossing_only():
    crossing = np.array([[10.0, -5.0], [14.0, -5.0], [14.0, 5.0], [10.0, 5.0]])
    vm = VectorMap('t', crossings=(crossing,), drivable_areas=(ROAD,))
    style = plain_style()
    texture = rasterise_ground(vm, np.array([0.0, 0.0]), 20.0, 0.05, style, 3)
    ys = np.arange(-4.9, 4.9, 0.05)
    painted = np.array([is_paint(texel(texture, 12.0, y)) for y in ys])
    assert painted.mean() == pytest.approx(0.5 / 1.2, abs=0.08)
    edges = np.flatnonzero(np.diff(painted.astype(int)))
    runs = np.diff(edges) * 0.05
    assert np.all((np.abs(runs - 0.5) < 0.15) | (np.abs(runs - 0.7) < 0.15))
    assert not any(is_paint(texel(texture, x, 0.0)) for x in (8.0, 16.0))


def test_no_kerb_at_the_seam_of_adjacent_drivable_polygons():
    left = np.array([[-30.0, -5.0], [0.0, -5.0], [0.0, 5.0], [-30.0, 5.0]])
    right = np.array([[0.0, -5.0], [30.0, -5.0], [30.0, 5.0], [0.0, 5.0]])
    vm = VectorMap('t', drivable_areas=(left, right))
    texture = rasterise_ground(vm, np.array([0.0, 0.0]), 20.0, 0.05, plain_style(), 4)
    for y in (-3.0, 0.0, 3.0):
        np.testing.assert_allclose(texel(texture, 0.0, y), ASPHALT, atol=1)


def test_textures_around_different_points_agree_where_they_overlap():
    style = sample_scene_appearance(np.random.default_rng(3))  # with noise and shadows
    vm = VectorMap('t', dividers=(straight(-1.75, style='dashed'), straight(3.0)),
                   drivable_areas=(ROAD,))
    a = rasterise_ground(vm, np.array([0.0, 0.0]), 20.0, 0.05, style, 9)
    b = rasterise_ground(vm, np.array([3.3, -1.2]), 20.0, 0.05, style, 9)
    offset = np.round((b.origin_xy - a.origin_xy) / 0.05).astype(int)
    assert np.all(offset % 8 == 0)  # origins on the aligned grid
    dc, dr = offset
    # Compare the middle of the overlap (edges differ: the kerb distance sees less road).
    crop_a = a.image[dr + 100:dr + 500, dc + 100:dc + 500].astype(int)
    crop_b = b.image[100:500, 100:500].astype(int)
    assert np.mean(np.abs(crop_a - crop_b) <= 1) > 0.99


def test_tyre_tracks_darken_the_wheel_paths_of_lanes():
    lane = Lane('l0', np.stack([np.linspace(-60.0, 60.0, 25), np.full(25, 2.0)], axis=1))
    vm = VectorMap('t', drivable_areas=(ROAD,), lanes=(lane,))
    texture = rasterise_ground(vm, np.array([0.0, 0.0]), 20.0, 0.05,
                               plain_style(tyre_tracks=0.1), 5)
    track = texel(texture, 3.0, 2.0 + 0.85).mean()
    assert track < texel(texture, 3.0, 2.0).mean() - 3  # between the wheels: less worn
    assert track < texel(texture, 3.0, -3.0).mean() - 5  # away from any lane


def test_line_style_crossings_paint_the_two_long_sides():
    crossing = np.array([[10.0, -5.0], [14.0, -5.0], [14.0, 5.0], [10.0, 5.0]])
    vm = VectorMap('t', crossings=(crossing,), drivable_areas=(ROAD,))
    texture = rasterise_ground(vm, np.array([0.0, 0.0]), 20.0, 0.05,
                               plain_style(crossing_lines=1.0), 3)
    for x in (10.1, 13.9):  # the long sides (x = 10 and x = 14), 0.3 m wide
        assert all(is_paint(texel(texture, x, y)) for y in (-4.0, 0.0, 4.0))
    assert not any(is_paint(texel(texture, x, 0.0)) for x in (10.6, 12.0, 13.4))


def test_roads_without_kerb_or_sidewalk_go_straight_to_the_verge():
    style = plain_style(kerb_width_m=0.0, sidewalk_width_m=0.0)
    vm = VectorMap('t', drivable_areas=(ROAD,))
    texture = rasterise_ground(vm, np.array([0.0, 0.0]), 20.0, 0.05, style, 1)
    np.testing.assert_allclose(texel(texture, 2.0, 4.8), ASPHALT, atol=1)
    for y in (5.1, 5.3, 7.0):
        np.testing.assert_allclose(texel(texture, 2.0, y), VERGE, atol=1)
