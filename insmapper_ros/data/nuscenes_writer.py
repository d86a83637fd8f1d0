"""Write a :class:`World` as a nuScenes-format dataset that ``nuscenes.NuScenes`` opens unchanged.

Layout (nuScenes v1.0, devkit 1.2)::

    <dataroot>/v1.0-<name>/{scene,sample,sample_data,calibrated_sensor,ego_pose,sensor,log,map,
                            category,attribute,visibility,instance,sample_annotation}.json
    <dataroot>/samples/CAM_*/<log>__<CHANNEL>__<timestamp_us>.jpg
    <dataroot>/sweeps/CAM_*/<log>__<CHANNEL>__<timestamp_us>.jpg       (optional sweeps)
    <dataroot>/samples/LIDAR_TOP/<log>__LIDAR_TOP__<timestamp_us>.pcd.bin   (zero points)
    <dataroot>/maps/<token>.png            (drivable-area raster, 1 px/m, for map.filename)
    <dataroot>/maps/expansion/<location>.json   (see nuscenes_map_writer)

Timing: one sample per world pose; the sample's time is its LIDAR_TOP keyframe time (the pose's
``stamp_ns`` floored to microseconds, nuScenes' unit). The cameras fire after it at the measured
nuScenes offsets (docs/spec/ros.md section 3, :data:`CAMERA_OFFSETS_US`; a camera not in that table
fires at the sample time). Every camera image is
rendered at the ego pose of **its own timestamp**, interpolated between the world's keyframe
poses (translation linear, rotation slerp; extrapolated from the last interval after the last
pose), and that pose is its ``ego_pose`` record, as in real nuScenes where every sample_data has
its own ego pose.

Camera channels are the ROS camera names upper-cased (``cam_front`` -> ``CAM_FRONT``); the
``calibrated_sensor`` of a camera is ``base_link <- optical`` (nuScenes camera frames are
optical), rotation (w, x, y, z). No annotations (boxes) are written: ``instance`` and
``sample_annotation`` are empty, ``category`` / ``attribute`` / ``visibility`` hold the standard
nuScenes records the devkit expects to exist.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from insmapper_ros.data.nuscenes_map_writer import make_token, write_map_expansion
from insmapper_ros.errors import ConfigError, DataError
from insmapper_ros.geometry import make_transform, quaternion_to_rotation, rotation_to_quaternion
from insmapper_ros.rig import CameraModel
from insmapper_ros.world import EgoPose, World

# Camera firing offsets after the LIDAR_TOP keyframe time in microseconds (docs/spec/ros.md 3).
CAMERA_OFFSETS_US: dict[str, int] = {
    'CAM_FRONT_LEFT': 7_000, 'CAM_FRONT': 15_000, 'CAM_FRONT_RIGHT': 22_000,
    'CAM_BACK_RIGHT': 31_000, 'CAM_BACK': 40_000, 'CAM_BACK_LEFT': 49_000,
}
LIDAR_CHANNEL = 'LIDAR_TOP'
VISIBILITY_LEVELS = (('1', 'v0-40'), ('2', 'v40-60'), ('3', 'v60-80'), ('4', 'v80-100'))

# (map_from_base (4, 4) at the image time, camera, seed) -> (H, W, 3) uint8 RGB image.
RenderFn = Callable[[np.ndarray, CameraModel, int], np.ndarray]


@dataclass(frozen=True)
class NuScenesWriteSummary:
    """What :func:`write_nuscenes` wrote.

    Attributes:
        dataroot: the dataset root.
        version: the table folder name, e.g. ``v1.0-mini``.
        scene_names: names of the scenes written.
        num_samples: keyframe samples written.
        num_images: camera images written.
    """

    dataroot: Path
    version: str
    scene_names: tuple[str, ...]
    num_samples: int
    num_images: int


def camera_channel(camera_name: str) -> str:
    """ROS camera name -> nuScenes channel, ``cam_front`` -> ``CAM_FRONT``."""
    return camera_name.upper()


def interpolate_pose(poses: tuple[EgoPose, ...], stamp_ns: int) -> np.ndarray:
    """``map <- base_link`` at ``stamp_ns``: linear translation, slerp rotation.

    Between two poses it interpolates; outside them it extrapolates from the nearest interval
    (a single pose is held).
    """
    if len(poses) == 1:
        return poses[0].map_from_base.copy()
    stamps = np.array([p.stamp_ns for p in poses], dtype=np.int64)
    i = int(np.clip(np.searchsorted(stamps, stamp_ns, side='right') - 1, 0, len(poses) - 2))
    a, b = poses[i], poses[i + 1]
    t = (stamp_ns - a.stamp_ns) / float(b.stamp_ns - a.stamp_ns)
    qa = rotation_to_quaternion(a.map_from_base[:3, :3])
    qb = rotation_to_quaternion(b.map_from_base[:3, :3])
    translation = (1 - t) * a.map_from_base[:3, 3] + t * b.map_from_base[:3, 3]
    return make_transform(quaternion_to_rotation(_slerp(qa, qb, t)), translation)


def _slerp(qa: np.ndarray, qb: np.ndarray, t: float) -> np.ndarray:
    dot = float(np.dot(qa, qb))
    if dot < 0:
        qb, dot = -qb, -dot
    if dot > 0.9995:
        q = qa + t * (qb - qa)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - t) * theta) * qa + np.sin(t * theta) * qb) / np.sin(theta)


def _pose_record(token: str, stamp_us: int, map_from_base: np.ndarray) -> dict:
    return {'token': token, 'timestamp': stamp_us,
            'rotation': rotation_to_quaternion(map_from_base[:3, :3]).tolist(),
            'translation': map_from_base[:3, 3].tolist()}


def _calibration_record(token: str, sensor_token: str, sensor_from: np.ndarray,
                        intrinsics: np.ndarray | None) -> dict:
    return {'token': token, 'sensor_token': sensor_token,
            'translation': sensor_from[:3, 3].tolist(),
            'rotation': rotation_to_quaternion(sensor_from[:3, :3]).tolist(),
            'camera_intrinsic': [] if intrinsics is None else intrinsics.tolist()}


def _encode_jpeg(rgb: np.ndarray, quality: int, what: str) -> bytes:
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise DataError(f'{what}: render returned {rgb.dtype} {rgb.shape}, need (H, W, 3) uint8')
    ok, buf = cv2.imencode('.jpg', cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise DataError(f'{what}: JPEG encoding failed')
    return buf.tobytes()


def _static_tables(location: str, log_names: list[str], map_token: str) -> dict[str, list]:
    log = [{'token': make_token('log', name), 'logfile': name, 'vehicle': 'insmapper-sim',
            'date_captured': '2026-01-01', 'location': location} for name in log_names]
    return {
        'log': log,
        'map': [{'token': map_token, 'log_tokens': [r['token'] for r in log],
                 'category': 'semantic_prior', 'filename': f'maps/{map_token}.png'}],
        'category': [{'token': make_token('category', 'vehicle.car'), 'name': 'vehicle.car',
                      'description': 'Vehicle designed primarily for personal use.'}],
        'attribute': [{'token': make_token('attribute', 'vehicle.parked'),
                       'name': 'vehicle.parked', 'description': 'Vehicle is stationary.'}],
        'visibility': [{'token': t, 'level': lvl, 'description': f'visibility {lvl}'}
                       for t, lvl in VISIBILITY_LEVELS],
        'instance': [], 'sample_annotation': [],
    }


def _write_drivable_png(world: World, path: Path) -> None:
    """The ``map`` table's raster: drivable area at 1 px/m over the map's bounding box."""
    rings = [np.asarray(r)[:, :2] for r in world.vector_map.drivable_areas]
    pts = np.concatenate(rings) if rings else np.zeros((1, 2))
    size = np.maximum(np.ceil(pts.max(axis=0)).astype(int) + 1, 1)
    mask = np.zeros((int(size[1]), int(size[0])), dtype=np.uint8)
    for ring in rings:
        cv2.fillPoly(mask, [np.round(ring).astype(np.int32)], 255)
    cv2.imwrite(str(path), np.flipud(mask))


class _SceneWriter:
    """Writes the sample / sample_data / ego_pose records and files of the scenes."""

    def __init__(self, world: World, root: Path, render: RenderFn, tables: dict[str, list],
                 channels: list[str], jpeg_quality: int, seed: int) -> None:
        self.world, self.root, self.render, self.tables = world, root, render, tables
        self.channels, self.jpeg_quality, self.seed = channels, jpeg_quality, seed
        self.num_images = 0

    def sample_data(self, scene: str, logfile: str, sample_token: str, pose_index: int,
                    channel: str, stamp_us: int, sweep: int) -> dict:
        """Write one image (or empty LIDAR_TOP file) and its ego pose; returns its record.

        ``sweep`` is 0 for the keyframe, n >= 1 for the n-th sweep after it.
        """
        j = self.channels.index(channel)
        key_frame = sweep == 0
        is_lidar = channel == LIDAR_CHANNEL
        pose = (self.world.poses[pose_index].map_from_base if is_lidar
                else interpolate_pose(self.world.poses, stamp_us * 1000))
        filename = (f'{"samples" if key_frame else "sweeps"}/{channel}/'
                    f'{logfile}__{channel}__{stamp_us}.{"pcd.bin" if is_lidar else "jpg"}')
        (self.root / filename).parent.mkdir(parents=True, exist_ok=True)
        width = height = 0
        if is_lidar:
            (self.root / filename).write_bytes(b'')
        else:
            cam = self.world.rig.cameras[j]
            rgb = self.render(pose, cam, self.seed * 1_000_003 + pose_index * 64 + sweep)
            (self.root / filename).write_bytes(
                _encode_jpeg(rgb, self.jpeg_quality, f'{scene} {channel} {stamp_us}'))
            height, width = rgb.shape[:2]
            self.num_images += 1
        token = make_token('sample_data', scene, channel, stamp_us)
        self.tables['ego_pose'].append(_pose_record(token, stamp_us, pose))
        return {'token': token, 'sample_token': sample_token, 'ego_pose_token': token,
                'calibrated_sensor_token': self.tables['calibrated_sensor'][j]['token'],
                'timestamp': stamp_us, 'fileformat': 'pcd' if is_lidar else 'jpg',
                'is_key_frame': key_frame, 'height': height, 'width': width,
                'filename': filename, 'prev': '', 'next': ''}

    def scene(self, index: int, name: str, lo: int, hi: int, sweeps_per_sample: int,
              progress: Callable[[int], None] | None) -> None:
        """Write the samples of poses ``lo .. hi - 1`` as scene ``name``."""
        log = self.tables['log'][index]
        stamps_us = [p.stamp_ns // 1000 for p in self.world.poses]
        tokens = [make_token('sample', name, i) for i in range(lo, hi)]
        chain: dict[str, list[dict]] = {ch: [] for ch in self.channels}
        for k, i in enumerate(range(lo, hi)):
            self.tables['sample'].append({
                'token': tokens[k], 'timestamp': stamps_us[i],
                'scene_token': make_token('scene', name),
                'prev': tokens[k - 1] if k > 0 else '',
                'next': tokens[k + 1] if k + 1 < len(tokens) else ''})
            for ch in self.channels:
                offset = CAMERA_OFFSETS_US.get(ch, 0) if ch != LIDAR_CHANNEL else 0
                chain[ch].append(self.sample_data(name, log['logfile'], tokens[k], i, ch,
                                                  stamps_us[i] + offset, 0))
                if ch == LIDAR_CHANNEL or k + 1 == len(tokens):
                    continue
                # Sweeps: evenly spaced camera images until the next keyframe (nuScenes: 12 Hz
                # cameras, 2 Hz keyframes, so about 5 per interval).
                step = (stamps_us[i + 1] - stamps_us[i]) / (sweeps_per_sample + 1)
                for n in range(1, sweeps_per_sample + 1):
                    chain[ch].append(self.sample_data(
                        name, log['logfile'], tokens[k], i, ch,
                        stamps_us[i] + int(round(n * step)) + offset, n))
            if progress is not None:
                progress(1)
        for records in chain.values():
            for a, b in zip(records[:-1], records[1:], strict=True):
                a['next'], b['prev'] = b['token'], a['token']
            self.tables['sample_data'].extend(records)
        self.tables['scene'].append({
            'token': make_token('scene', name), 'log_token': log['token'],
            'nbr_samples': hi - lo, 'first_sample_token': tokens[0],
            'last_sample_token': tokens[-1], 'name': name,
            'description': f'{self.world.name} poses {lo}..{hi - 1}'})


def write_nuscenes(world: World, dataroot: str | Path, render: RenderFn, *,
                   version: str = 'v1.0-mini', location: str = 'boston-seaport',
                   num_scenes: int = 1, sweeps_per_sample: int = 0, jpeg_quality: int = 90,
                   seed: int = 0,
                   progress: Callable[[int], None] | None = None) -> NuScenesWriteSummary:
    """Write ``world`` as a nuScenes-format dataset (layout in the module docstring).

    Args:
        world: the world; its poses become the keyframe samples (in time order, distinct
            microsecond stamps). Its rig names the cameras.
        dataroot: output root; created if missing.
        render: renders one camera image, see :data:`RenderFn`.
        version: table folder name, ``v1.0-<something>``.
        location: the map name (one of NuScenesMap's four locations).
        num_scenes: split the poses into this many consecutive scenes (one log each).
        sweeps_per_sample: non-keyframe camera images (``sweeps/CAM_*``) between consecutive
            keyframes, evenly spaced (real nuScenes: about 5).
        jpeg_quality: fixed JPEG quality, so output is reproducible.
        seed: base seed; the images of pose ``i`` (sweep ``n`` after it, 0 for the keyframe)
            are rendered with ``seed * 1000003 + 64 * i + n``, the same for every camera (so
            one set shares its lighting).
        progress: optional callback called with 1 after each sample.

    Returns:
        A :class:`NuScenesWriteSummary`.

    Raises:
        ConfigError: on a bad version, location, scene or sweep count or unordered poses.
    """
    if not version.startswith('v1.0-'):
        raise ConfigError(f'nuScenes version {version!r} must look like v1.0-<name>')
    stamps_us = [p.stamp_ns // 1000 for p in world.poses]
    if len(stamps_us) < 1 or any(b <= a for a, b in zip(stamps_us, stamps_us[1:], strict=False)):
        raise ConfigError(f'world {world.name!r}: poses must be non-empty with increasing '
                          f'microsecond stamps, got {stamps_us[:5]}...')
    if not 1 <= num_scenes <= len(world.poses):
        raise ConfigError(f'num_scenes={num_scenes} must be in [1, {len(world.poses)}]')
    if not 0 <= sweeps_per_sample < 64:
        raise ConfigError(f'sweeps_per_sample={sweeps_per_sample} must be in [0, 63]')
    root = Path(dataroot)
    (root / version).mkdir(parents=True, exist_ok=True)
    write_map_expansion(world.vector_map, root, location)

    channels = [camera_channel(c.name) for c in world.rig.cameras] + [LIDAR_CHANNEL]
    sensors = [{'token': make_token('sensor', ch), 'channel': ch,
                'modality': 'lidar' if ch == LIDAR_CHANNEL else 'camera'} for ch in channels]
    calib = [_calibration_record(make_token('calibrated_sensor', c.name), sensors[i]['token'],
                                 c.base_from_optical, c.intrinsics)
             for i, c in enumerate(world.rig.cameras)]
    # LIDAR_TOP only carries the sample time; it sits at the base_link origin.
    calib.append(_calibration_record(make_token('calibrated_sensor', LIDAR_CHANNEL),
                                     sensors[-1]['token'], np.eye(4), None))
    map_token = make_token('map', location)
    tables = _static_tables(location, [f'{world.name}-log-{i}' for i in range(num_scenes)],
                            map_token)
    tables.update(sensor=sensors, calibrated_sensor=calib, scene=[], sample=[],
                  sample_data=[], ego_pose=[])

    writer = _SceneWriter(world, root, render, tables, channels, jpeg_quality, seed)
    bounds = np.linspace(0, len(world.poses), num_scenes + 1).round().astype(int)
    scene_names = [f'scene-{i + 1:04d}' for i in range(num_scenes)]
    for s, name in enumerate(scene_names):
        writer.scene(s, name, int(bounds[s]), int(bounds[s + 1]), sweeps_per_sample, progress)

    _write_drivable_png(world, root / 'maps' / f'{map_token}.png')
    for table, records in tables.items():
        (root / version / f'{table}.json').write_text(json.dumps(records, indent=0))
    return NuScenesWriteSummary(root, version, tuple(scene_names), len(world.poses),
                                writer.num_images)
