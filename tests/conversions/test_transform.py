import numpy as np
import pytest

from insmapper_ros.geometry import make_transform, quaternion_to_rotation
from msg_conversions import ConversionError
from msg_conversions.transform import (
    StaticTransformStore,
    matrix_to_transform_stamped,
    transform_to_matrix,
    transforms_to_tf_message,
)


def _random_transform(rng):
    q = rng.normal(size=4)
    return make_transform(quaternion_to_rotation(q), rng.normal(size=3) * 5)


def test_round_trip(types):
    rng = np.random.default_rng(0)
    for _ in range(20):
        m = _random_transform(rng)
        msg = matrix_to_transform_stamped(m, 'base_link', 'cam_optical', 42, types)
        assert msg.header.frame_id == 'base_link' and msg.child_frame_id == 'cam_optical'
        np.testing.assert_allclose(transform_to_matrix(msg), m, atol=1e-12)
        np.testing.assert_allclose(transform_to_matrix(msg.transform), m, atol=1e-12)


def test_unnormalised_quaternion_is_normalised(types):
    msg = matrix_to_transform_stamped(np.eye(4), 'a', 'b', 0, types)
    msg.transform.rotation.w = 3.0
    np.testing.assert_allclose(transform_to_matrix(msg), np.eye(4), atol=1e-12)


@pytest.mark.parametrize('w', [0.0, float('nan')])
def test_bad_quaternions_rejected(types, w):
    msg = matrix_to_transform_stamped(np.eye(4), 'a', 'b', 0, types)
    msg.transform.rotation.w = w
    with pytest.raises(ConversionError, match="'a' -> 'b'"):
        transform_to_matrix(msg)


def test_chain_composes_to_product(types):
    rng = np.random.default_rng(1)
    base_from_mount, mount_from_cam, base_from_other = (_random_transform(rng) for _ in range(3))
    store = StaticTransformStore()
    tf = transforms_to_tf_message([
        matrix_to_transform_stamped(base_from_mount, 'base_link', 'mount', 0, types),
        matrix_to_transform_stamped(mount_from_cam, 'mount', 'cam_optical', 0, types),
        matrix_to_transform_stamped(base_from_other, 'base_link', 'other_optical', 0, types),
    ], types)
    assert store.add_tf_message(tf) == 3
    np.testing.assert_allclose(store.lookup('base_link', 'cam_optical'),
                               base_from_mount @ mount_from_cam, atol=1e-9)
    np.testing.assert_allclose(store.lookup('cam_optical', 'base_link'),
                               np.linalg.inv(base_from_mount @ mount_from_cam), atol=1e-9)
    np.testing.assert_allclose(
        store.lookup('other_optical', 'cam_optical'),
        np.linalg.inv(base_from_other) @ base_from_mount @ mount_from_cam, atol=1e-9)
    np.testing.assert_array_equal(store.lookup('mount', 'mount'), np.eye(4))


def test_missing_chain_lists_known_frames():
    store = StaticTransformStore()
    store.add('base_link', 'cam_front_optical', np.eye(4))
    known = r"known frames: \['base_link', 'cam_front_optical'\]"
    with pytest.raises(ConversionError, match=known):
        store.lookup('base_link', 'cam_back_optical')


def test_readding_an_edge_replaces_it():
    store = StaticTransformStore()
    store.add('base_link', 'cam', np.eye(4))
    moved = make_transform(np.eye(3), [1.0, 2.0, 3.0])
    store.add('base_link', 'cam', moved)
    np.testing.assert_array_equal(store.lookup('base_link', 'cam'), moved)
    with pytest.raises(ConversionError):
        store.add('cam', 'cam', np.eye(4))
