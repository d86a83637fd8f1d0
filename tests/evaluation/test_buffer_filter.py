import numpy as np

from insmapper_ros.evaluation.buffer_filter import buffer_polylines, buffers_intersect
from insmapper_ros.evaluation.resample import resample_polylines


def _shapely_truth(a, b):
    return np.array([pa.intersects(pb) for pa, pb in
                     zip(buffer_polylines(a), buffer_polylines(b), strict=True)])


def test_equals_shapely_on_random_pairs_near_and_far():
    rng = np.random.default_rng(1)
    n = 300
    a = resample_polylines([np.cumsum(rng.normal(0, 1.5, (6, 2)), axis=0) for _ in range(n)], 30)
    # Copies moved by 0 .. 8 m: spans intersecting, touching-range and far pairs.
    b = a + rng.uniform(-8, 8, (n, 1, 2))
    got = buffers_intersect(a, b)
    np.testing.assert_array_equal(got, _shapely_truth(a, b))
    assert 0.1 < got.mean() < 0.9  # both outcomes occur


def test_flat_caps_keep_collinear_lines_with_a_gap_apart():
    base = resample_polylines([np.array([[0.0, 0.0], [1.0, 0.0]])], 100)
    gap = resample_polylines([np.array([[1.3, 0.0], [2.3, 0.0]])], 100)
    side = resample_polylines([np.array([[0.0, 3.9], [1.0, 3.9]])], 100)  # 3.9 m < 2 x 2 m
    far = resample_polylines([np.array([[0.0, 4.1], [1.0, 4.1]])], 100)
    lines = np.concatenate([gap, side, far])
    got = buffers_intersect(lines, np.repeat(base, 3, axis=0))
    np.testing.assert_array_equal(got, [False, True, False])
    np.testing.assert_array_equal(got, _shapely_truth(lines, np.repeat(base, 3, axis=0)))


def test_zero_length_prediction_never_intersects():
    dot = np.zeros((1, 100, 2))
    line = resample_polylines([np.array([[-1.0, 0.0], [1.0, 0.0]])], 100)
    assert not buffers_intersect(dot, line)[0]
