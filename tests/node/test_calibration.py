import numpy as np
import pytest

from insmapper_ros.errors import CalibrationError
from insmapper_ros.geometry import quaternion_to_rotation, rotation_to_quaternion
from insmapper_ros.node.calibration import load_extrinsics_file


def test_matrix_and_quaternion_forms(tmp_path):
    r = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    q = rotation_to_quaternion(r)
    m = np.eye(4)
    m[:3, 3] = [-1.0, 0.0, 1.5]
    path = tmp_path / 'rig.yaml'
    path.write_text(
        'frame_id: base_link\ncameras:\n'
        f'  cam_front:\n    translation: [1.7, 0.0, 1.5]\n    rotation_wxyz: {q.tolist()}\n'
        f'  cam_back:\n    base_from_optical: {m.tolist()}\n')
    ext = load_extrinsics_file(path, 'base_link')
    np.testing.assert_allclose(ext['cam_front'][:3, :3], quaternion_to_rotation(q), atol=1e-12)
    np.testing.assert_allclose(ext['cam_front'][:3, :3], r, atol=1e-9)
    np.testing.assert_allclose(ext['cam_front'][:3, 3], [1.7, 0.0, 1.5])
    np.testing.assert_allclose(ext['cam_back'], m)


@pytest.mark.parametrize('body, fragment', [
    ('cameras:\n  cam_front:\n    base_from_optical: [[1, 0], [0, 1]]\n', 'shape'),
    ('cameras:\n  cam_front:\n    translation: [0, 0, 0]\n    rotation_wxyz: [2, 0, 0, 0]\n',
     'unit quaternion'),
    ('cameras:\n  cam_front:\n    base_from_optical: '
     '[[.nan, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n', 'not finite'),
    ('cameras:\n  cam_front: {}\n', 'needs base_from_optical'),
    ('frame_id: base_footprint\ncameras: {}\n', 'base_footprint'),
    ('just text\n', 'cameras'),
])
def test_bad_files_name_the_problem(tmp_path, body, fragment):
    path = tmp_path / 'rig.yaml'
    path.write_text(body)
    with pytest.raises(CalibrationError, match=fragment):
        load_extrinsics_file(path, 'base_link')


def test_missing_file(tmp_path):
    with pytest.raises(CalibrationError, match='nope.yaml'):
        load_extrinsics_file(tmp_path / 'nope.yaml', 'base_link')
