import numpy as np
import pytest
from shapely.geometry import LineString

from insmapper_ros.errors import InputError
from insmapper_ros.evaluation.resample import resample_polylines


def _shapely_resample(points, n):
    line = LineString(points)
    return np.array([line.interpolate(d).coords[0] for d in np.linspace(0, line.length, n)])


def test_matches_shapely_interpolate_for_mixed_lengths():
    rng = np.random.default_rng(0)
    lines = [rng.normal(size=(n, 2)) * 5 for n in (2, 3, 20, 57)]
    lines.append(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [3.0, 0.0]]))
    out = resample_polylines(lines, 100)
    assert out.shape == (5, 100, 2)
    for line, got in zip(lines, out, strict=True):
        np.testing.assert_allclose(got, _shapely_resample(line, 100), atol=1e-9)


def test_points_are_evenly_spaced_and_keep_end_points():
    line = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 9.0]])  # length 10, uneven vertices
    out = resample_polylines([line], 11)[0]
    steps = np.linalg.norm(np.diff(out, axis=0), axis=1)
    np.testing.assert_allclose(steps, 1.0, atol=1e-12)
    np.testing.assert_array_equal(out[0], line[0])
    np.testing.assert_array_equal(out[-1], line[-1])


def test_closed_ring_stays_closed_and_zero_length_line_repeats_its_point():
    ring = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [0.0, 0.0]])
    out = resample_polylines([ring, np.array([[1.0, 2.0], [1.0, 2.0]])], 9)
    np.testing.assert_array_equal(out[0, 0], out[0, -1])
    np.testing.assert_allclose(out[0, 2], [2.0, 0.0])  # perimeter 8, step 1
    np.testing.assert_array_equal(out[1], np.tile([1.0, 2.0], (9, 1)))


def test_empty_input_and_errors():
    assert resample_polylines([], 100).shape == (0, 100, 2)
    with pytest.raises(InputError, match=r'\(1, 2\)'):
        resample_polylines([np.zeros((1, 2))])
    with pytest.raises(InputError, match='n_points'):
        resample_polylines([np.zeros((2, 2))], n_points=1)
    with pytest.raises(InputError, match='non-finite'):
        resample_polylines([np.array([[0.0, 0.0], [np.nan, 1.0]])])
