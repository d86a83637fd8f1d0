"""Rig extrinsics from a calibration YAML file (``calibration.source: file``).

ROS-free. The file gives ``frame_id <- <camera>_optical`` per camera, either as a 4x4 matrix or
as a translation in metres plus a unit quaternion (w, x, y, z)::

    frame_id: base_link
    cameras:
      cam_front:
        translation: [1.70, 0.02, 1.51]
        rotation_wxyz: [0.50, -0.50, 0.50, -0.50]
      cam_back:
        base_from_optical: [[...], [...], [...], [0, 0, 0, 1]]

Intrinsics still come from each camera's CameraInfo.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from insmapper_ros.errors import CalibrationError
from insmapper_ros.geometry import make_transform, quaternion_to_rotation


def _camera_transform(path: Path, camera: str, entry: object) -> np.ndarray:
    if not isinstance(entry, dict):
        raise CalibrationError(f'{path}: camera {camera!r} must be a mapping, got {entry!r}')
    if 'base_from_optical' in entry:
        matrix = np.asarray(entry['base_from_optical'], dtype=np.float64)
        if matrix.shape != (4, 4):
            raise CalibrationError(f'{path}: camera {camera!r} base_from_optical has shape '
                                   f'{matrix.shape}, expected (4, 4)')
    elif 'translation' in entry and 'rotation_wxyz' in entry:
        t = np.asarray(entry['translation'], dtype=np.float64)
        q = np.asarray(entry['rotation_wxyz'], dtype=np.float64)
        if t.shape != (3,) or q.shape != (4,):
            raise CalibrationError(f'{path}: camera {camera!r} needs translation [x, y, z] and '
                                   f'rotation_wxyz [w, x, y, z], got {t.tolist()} {q.tolist()}')
        if not np.all(np.isfinite(q)) or not abs(np.linalg.norm(q) - 1.0) < 1e-3:
            raise CalibrationError(f'{path}: camera {camera!r} rotation_wxyz {q.tolist()} '
                                   'is not a unit quaternion')
        matrix = make_transform(quaternion_to_rotation(q), t)
    else:
        raise CalibrationError(f'{path}: camera {camera!r} needs base_from_optical or '
                               f'translation + rotation_wxyz, got keys {sorted(entry)}')
    if not np.all(np.isfinite(matrix)):
        raise CalibrationError(f'{path}: camera {camera!r} transform is not finite')
    return matrix


def load_extrinsics_file(path: str | Path, frame_id: str) -> dict[str, np.ndarray]:
    """Per camera (4, 4) float64 ``frame_id <- <camera>_optical`` from a calibration YAML.

    Raises:
        CalibrationError: for a missing or malformed file, a frame other than ``frame_id``,
            or a bad transform (naming the camera).
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise CalibrationError(f'cannot read calibration file {str(path)!r}: {err}') from err
    if not isinstance(data, dict) or not isinstance(data.get('cameras'), dict):
        raise CalibrationError(f'{path}: expected a mapping with a cameras: section')
    file_frame = data.get('frame_id', frame_id)
    if file_frame != frame_id:
        raise CalibrationError(f'{path}: transforms are relative to {file_frame!r}, '
                               f'the node frame_id is {frame_id!r}')
    return {str(cam): _camera_transform(path, str(cam), entry)
            for cam, entry in data['cameras'].items()}
