"""A small Argoverse 2 sensor log in AV2's real layout, made from data the repository carries.

The AV2 tests read ``../shared/data/av2`` when it is there; a clone does not have it. This
module writes a stand-in from what the repository does carry:

- ``calibration/``: the ring calibration of log 7fab2350, copied into
  :data:`insmapper_ros.data.builtin_rigs.AV2_RING_CALIBRATION`;
- ``city_SE3_egovehicle.feather``: the ego trajectory of ``bags/sample_av2`` (its ``/tf``,
  the same log's poses at the 2 Hz samples);
- ``map/log_map_archive_*.json``: a synthetic two-lane road along that trajectory, in the AV2
  map JSON schema: lane segments with painted boundaries and successors, a pedestrian
  crossing, a drivable area. Its ground truth therefore has all four classes at every pose.

No ground-height raster and no camera images (tests add JPEGs where they need them).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather

from insmapper_ros.bags import iter_messages
from insmapper_ros.data.builtin_rigs import AV2_RING_CALIBRATION
from insmapper_ros.geometry import rotation_to_quaternion
from insmapper_ros.rig import AV2_RING_CAMERAS
from insmapper_ros.topics import BASE_FRAME, MAP_FRAME, TF_TOPIC
from msg_conversions.transform import transform_to_matrix

SAMPLE_AV2 = Path(__file__).resolve().parents[2] / 'bags' / 'sample_av2'
LOG_ID = '7fab2350-7eaf-3b7e-a39d-6937a4c1bede'  # the log the sample bag was rendered from
LANE_WIDTH_M = 3.5
SEGMENT_POINTS = 16  # 2 m spacing: 30 m lane segments, as AV2's are tens of metres long


def sample_trajectory() -> list[tuple[int, np.ndarray]]:
    """``(stamp_ns, map <- base_link)`` of every ``/tf`` ego pose in ``bags/sample_av2``."""
    poses = []
    for m in iter_messages(SAMPLE_AV2, [TF_TOPIC]):
        for t in m.msg.transforms:
            if (t.header.frame_id, t.child_frame_id) == (MAP_FRAME, BASE_FRAME):
                poses.append((m.log_time_ns, transform_to_matrix(t)))
    return poses


def _table(path: Path, columns: dict) -> None:
    feather.write_feather(pa.table(columns), str(path))


def _write_calibration(folder: Path) -> None:
    folder.mkdir(parents=True)
    rows = [(name, *AV2_RING_CALIBRATION[name]) for name in AV2_RING_CAMERAS]
    _table(folder / 'intrinsics.feather', {
        'sensor_name': [r[0] for r in rows], 'fx_px': [r[1] for r in rows],
        'fy_px': [r[1] for r in rows], 'cx_px': [r[2] for r in rows],
        'cy_px': [r[3] for r in rows], 'k1': [0.0] * 7, 'k2': [0.0] * 7, 'k3': [0.0] * 7,
        'width_px': [r[4] for r in rows], 'height_px': [r[5] for r in rows]})
    _table(folder / 'egovehicle_SE3_sensor.feather', {
        'sensor_name': [r[0] for r in rows],
        **{key: [r[6][i] for r in rows] for i, key in enumerate(('qw', 'qx', 'qy', 'qz'))},
        **{key: [r[7][i] for r in rows] for i, key in enumerate(('tx_m', 'ty_m', 'tz_m'))}})


def _write_poses(path: Path, poses: list[tuple[int, np.ndarray]]) -> None:
    quats = np.array([rotation_to_quaternion(p[:3, :3]) for _, p in poses])
    xyz = np.array([p[:3, 3] for _, p in poses])
    _table(path, {'timestamp_ns': [s for s, _ in poses],
                  **{key: quats[:, i] for i, key in enumerate(('qw', 'qx', 'qy', 'qz'))},
                  **{key: xyz[:, i] for i, key in enumerate(('tx_m', 'ty_m', 'tz_m'))}})


def _road_centre(poses: list[tuple[int, np.ndarray]]) -> tuple[np.ndarray, float]:
    """The ego path, extended 30 m at both ends, every 2 m; and the mean ego height."""
    xy = [poses[0][1][:2, 3] - 30.0 * poses[0][1][:2, 0]]
    for _, pose in poses:
        if np.linalg.norm(pose[:2, 3] - xy[-1]) > 0.5:  # the ego stops for a while
            xy.append(pose[:2, 3])
    xy.append(poses[-1][1][:2, 3] + 30.0 * poses[-1][1][:2, 0])
    xy = np.asarray(xy)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    s = np.arange(0.0, arc[-1], 2.0)
    centre = np.column_stack([np.interp(s, arc, xy[:, 0]), np.interp(s, arc, xy[:, 1])])
    return centre, float(np.mean([p[2, 3] for _, p in poses]))


def _points(xy: np.ndarray, z: float) -> list[dict]:
    return [{'x': float(x), 'y': float(y), 'z': z} for x, y in xy]


def road_map(poses: list[tuple[int, np.ndarray]]) -> dict:
    """The AV2 map JSON of a two-lane road along the trajectory (the ego in the right lane)."""
    centre, z = _road_centre(poses)
    tangent = np.gradient(centre, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    left = np.column_stack([-tangent[:, 1], tangent[:, 0]])

    def offset(k: float) -> np.ndarray:  # k lane widths to the left of the ego lane's centre
        return centre + k * LANE_WIDTH_M * left

    starts = list(range(0, len(centre) - 1, SEGMENT_POINTS - 1))
    lanes = {}
    for base, right_k, right_mark, left_mark in [(1, -0.5, 'SOLID_WHITE', 'DASHED_WHITE'),
                                                 (101, 0.5, 'DASHED_WHITE',
                                                  'DOUBLE_SOLID_YELLOW')]:
        right_line, left_line = offset(right_k), offset(right_k + 1.0)
        for j, start in enumerate(starts):
            part = slice(start, min(start + SEGMENT_POINTS, len(centre)))
            lane_id = base + j
            lanes[str(lane_id)] = {
                'id': lane_id, 'is_intersection': False, 'lane_type': 'VEHICLE',
                'left_lane_boundary': _points(left_line[part], z),
                'right_lane_boundary': _points(right_line[part], z),
                'left_lane_mark_type': left_mark, 'right_lane_mark_type': right_mark,
                'successors': [lane_id + 1] if j + 1 < len(starts) else [],
                'predecessors': [lane_id - 1] if j > 0 else []}
    # A crossing over both lanes where the ego passes its 10th sample.
    at = int(np.argmin(np.linalg.norm(centre - poses[10][1][:2, 3], axis=1)))
    across = [offset(-0.7), offset(1.7)]
    crossing = {'id': 900, 'edge1': _points(np.array([a[at] for a in across]), z),
                'edge2': _points(np.array([a[at + 2] for a in across]), z)}
    area = np.concatenate([offset(-0.7), offset(1.7)[::-1], offset(-0.7)[:1]])
    return {'lane_segments': lanes, 'pedestrian_crossings': {'900': crossing},
            'drivable_areas': {'800': {'id': 800, 'area_boundary': _points(area, z)}}}


def write_av2_log(root: Path) -> Path:
    """Write the stand-in log to ``root / LOG_ID`` (see the module docstring); its path."""
    log = root / LOG_ID
    poses = sample_trajectory()
    _write_calibration(log / 'calibration')
    _write_poses(log / 'city_SE3_egovehicle.feather', poses)
    (log / 'map').mkdir(parents=True)
    (log / 'map' / f'log_map_archive_{LOG_ID}____PIT_city_0.json').write_text(
        json.dumps(road_map(poses)))
    return log
