"""Read a nuScenes dataroot with nuscenes-devkit: map expansion -> VectorMap, scenes -> samples.

Map (docs/spec/data.md, docs/spec/model.md section 4), through ``NuScenesMap``:

- ``lane_divider`` + ``road_divider`` lines -> dividers (style from the first
  ``lane_divider_segments`` ``segment_type`` when present; road dividers are double solid
  yellow);
- ``ped_crossing`` polygons -> crossings;
- ``road_segment`` + ``lane`` polygons -> drivable areas (ground truth unions them);
- ``lane`` + ``lane_connector`` centre paths discretised at 0.5 m with
  ``arcline_path_utils.discretize_lane`` on ``get_arcline_path``, consecutive duplicate points
  dropped; ``connectivity`` -> successors / predecessors.

Scenes: per sample, its LIDAR_TOP (sample) time and ego pose, and the camera images with their
own stamps, ``calibrated_sensor`` (-> :class:`CameraModel`, ``base_link <- optical``) and ego
pose. nuScenes timestamps are microseconds; here they are nanoseconds (``* 1000``).

numpy 2: the devkit declares numpy<2 but the functions used here (table loading, ``NuScenesMap``
layers, ``extract_polygon`` / ``extract_line``, ``discretize_lane``) and those MapTR-style code
calls (``get_sample_data``, ``LidarPointCloud.from_file``, ``get_map_geom``, the explorer's
``_get_layer_line``, ``get_map_mask``, ``get_closest_lane``) work on numpy 2.4 unchanged (tested
in tests/data/test_nuscenes_writer.py); no workaround was needed.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from insmapper_ros.errors import CalibrationError, DataError
from insmapper_ros.geometry import make_transform, quaternion_to_rotation
from insmapper_ros.rig import NUSCENES_CAMERAS, CameraModel
from insmapper_ros.vector_map import Lane, PaintedLine, VectorMap

LANE_RESOLUTION_M = 0.5
LIDAR_CHANNEL = 'LIDAR_TOP'


@dataclass(frozen=True)
class CameraImage:
    """One camera image of a scene.

    Attributes:
        camera: ROS camera name (``CAM_FRONT`` -> ``cam_front``).
        channel: nuScenes channel.
        path: absolute path of the image file.
        stamp_ns: the image's own timestamp, nanoseconds.
        camera_model: intrinsics, size and ``base_link <- optical`` from calibrated_sensor.
        map_from_base: (4, 4) ego pose at the image time (``map <- base_link``).
        is_key_frame: True for the keyframe image of a sample.
        sample_token: token of the sample it belongs to (nuScenes links sweeps to one too).
    """

    camera: str
    channel: str
    path: Path
    stamp_ns: int
    camera_model: CameraModel
    map_from_base: np.ndarray
    is_key_frame: bool
    sample_token: str


@dataclass(frozen=True)
class NuScenesSample:
    """A keyframe sample.

    Attributes:
        token: sample token.
        stamp_ns: sample time (its LIDAR_TOP time), nanoseconds.
        map_from_base: (4, 4) ego pose at the sample time (LIDAR_TOP's ego pose; the first
            camera's when a dataset has no LIDAR_TOP).
        images: the keyframe camera images, in the dataset's channel order.
    """

    token: str
    stamp_ns: int
    map_from_base: np.ndarray
    images: tuple[CameraImage, ...]


def camera_name(channel: str) -> str:
    """Map a nuScenes channel to its ROS camera name, ``CAM_FRONT`` -> ``cam_front``."""
    return channel.lower()


def pose_matrix(record: dict) -> np.ndarray:
    """A nuScenes ``ego_pose`` / ``calibrated_sensor`` record -> 4x4 ``parent <- child``."""
    return make_transform(quaternion_to_rotation(np.asarray(record['rotation'])),
                          np.asarray(record['translation']))


def open_nuscenes(dataroot: str | Path, version: str):
    """Open a dataset with ``nuscenes.NuScenes`` (quietly).

    Raises:
        DataError: when the dataroot or ``<dataroot>/<version>`` does not exist or a table is
            missing or unreadable; the message names the path.
    """
    from nuscenes.nuscenes import NuScenes

    root = Path(dataroot)
    if not root.is_dir():
        raise DataError(f'nuScenes dataroot {str(root)!r} is not a directory')
    if not (root / version).is_dir():
        found = sorted(p.name for p in root.glob('v1.0-*'))
        raise DataError(f'nuScenes version folder {str(root / version)!r} not found; '
                        f'versions here: {found}')
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            return NuScenes(version=version, dataroot=str(root), verbose=False)
    except FileNotFoundError as err:
        raise DataError(f'nuScenes table missing: {err.filename}') from err
    except (KeyError, ValueError, AssertionError) as err:
        raise DataError(f'nuScenes tables in {str(root / version)!r} are malformed: '
                        f'{err!r}') from err


def find_scene(nusc, scene_name: str) -> dict:
    """Scene record by name; :class:`DataError` listing the known names otherwise."""
    for scene in nusc.scene:
        if scene['name'] == scene_name:
            return scene
    raise DataError(f'unknown nuScenes scene {scene_name!r}; known: '
                    f'{[s["name"] for s in nusc.scene]}')


def scene_location(nusc, scene: dict) -> str:
    """The map location of a scene (its log's ``location``)."""
    return nusc.get('log', scene['log_token'])['location']


def camera_model(nusc, sample_data: dict) -> CameraModel:
    """calibrated_sensor of a camera sample_data -> :class:`CameraModel` (``base <- optical``).

    Raises:
        CalibrationError: for a camera record without a 3x3 ``camera_intrinsic``.
    """
    calib = nusc.get('calibrated_sensor', sample_data['calibrated_sensor_token'])
    intrinsics = np.asarray(calib['camera_intrinsic'], dtype=np.float64)
    if intrinsics.shape != (3, 3):
        raise CalibrationError(f'{sample_data["channel"]}: camera_intrinsic '
                               f'{calib["camera_intrinsic"]!r} is not 3x3')
    return CameraModel(camera_name(sample_data['channel']), intrinsics,
                       int(sample_data['width']), int(sample_data['height']), pose_matrix(calib))


def _camera_image(nusc, sample_data: dict) -> CameraImage:
    return CameraImage(
        camera=camera_name(sample_data['channel']), channel=sample_data['channel'],
        path=Path(nusc.dataroot) / sample_data['filename'],
        stamp_ns=int(sample_data['timestamp']) * 1000,
        camera_model=camera_model(nusc, sample_data),
        map_from_base=pose_matrix(nusc.get('ego_pose', sample_data['ego_pose_token'])),
        is_key_frame=bool(sample_data['is_key_frame']),
        sample_token=sample_data['sample_token'])


def _camera_channels(sample: dict) -> list[str]:
    """Camera channels of a sample: the model's nuScenes order first, then any others sorted."""
    channels = [ch for ch in sample['data'] if ch.startswith('CAM')]
    order = {camera.upper(): i for i, camera in enumerate(NUSCENES_CAMERAS)}
    return sorted(channels, key=lambda ch: (order.get(ch, len(order)), ch))


def iter_samples(nusc, scene: dict) -> Iterator[NuScenesSample]:
    """The keyframe samples of a scene in time order."""
    token = scene['first_sample_token']
    while token:
        sample = nusc.get('sample', token)
        images = tuple(_camera_image(nusc, nusc.get('sample_data', sample['data'][ch]))
                       for ch in _camera_channels(sample))
        if LIDAR_CHANNEL in sample['data']:
            lidar = nusc.get('sample_data', sample['data'][LIDAR_CHANNEL])
            pose = pose_matrix(nusc.get('ego_pose', lidar['ego_pose_token']))
        elif images:
            pose = images[0].map_from_base
        else:
            raise DataError(f'sample {token!r} has neither camera nor LIDAR_TOP data')
        yield NuScenesSample(token, int(sample['timestamp']) * 1000, pose, images)
        token = sample['next']


def iter_sweep_images(nusc, scene: dict) -> list[CameraImage]:
    """Every camera image of a scene (keyframes and sweeps), sorted by stamp then camera.

    Each camera's sample_data chain is followed from the first sample's keyframe to the last
    sample's keyframe (sweeps after the last keyframe belong to no sample of the scene).
    """
    first = nusc.get('sample', scene['first_sample_token'])
    last = nusc.get('sample', scene['last_sample_token'])
    images = []
    for ch in _camera_channels(first):
        sd = nusc.get('sample_data', first['data'][ch])
        end_token = last['data'].get(ch)
        while True:
            images.append(_camera_image(nusc, sd))
            if sd['token'] == end_token or not sd['next']:
                break
            sd = nusc.get('sample_data', sd['next'])
    return sorted(images, key=lambda im: (im.stamp_ns, im.camera))


def _parse_segment_type(segment_type: str) -> PaintedLine | None:
    parts = segment_type.split('_')
    if len(parts) != 3 or parts[1] not in ('SOLID', 'DASHED'):
        return None
    return PaintedLine(np.zeros((0, 2)), parts[1].lower(), parts[2].lower(), parts[0] == 'DOUBLE')


def _divider(nusc_map, record: dict, road: bool) -> PaintedLine:
    points = np.asarray(nusc_map.extract_line(record['line_token']).coords, dtype=np.float64)
    if road:
        return PaintedLine(points, 'solid', 'yellow', True)
    segments = record.get('lane_divider_segments') or []
    style = _parse_segment_type(segments[0].get('segment_type', '')) if segments else None
    if style is None:
        return PaintedLine(points, 'dashed', 'white', False)
    return PaintedLine(points, style.style, style.color, style.double)


def _polygon_ring(nusc_map, polygon_token: str) -> np.ndarray:
    coords = np.asarray(nusc_map.extract_polygon(polygon_token).exterior.coords)
    return coords[:-1] if len(coords) > 1 and np.allclose(coords[0], coords[-1]) else coords


def _lane_centerline(nusc_map, token: str) -> np.ndarray:
    from nuscenes.map_expansion.arcline_path_utils import discretize_lane

    poses = np.asarray(discretize_lane(nusc_map.get_arcline_path(token), LANE_RESOLUTION_M))
    xy = poses[:, :2]
    keep = np.ones(len(xy), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-6
    return xy[keep]


def load_nuscenes_map(dataroot: str | Path, location: str) -> VectorMap:
    """The map expansion of ``location`` as a :class:`VectorMap` (rules in module docstring).

    Raises:
        DataError: when ``maps/expansion/<location>.json`` is missing or malformed.
    """
    from nuscenes.map_expansion.map_api import NuScenesMap

    path = Path(dataroot) / 'maps' / 'expansion' / f'{location}.json'
    if not path.is_file():
        raise DataError(f'nuScenes map expansion {str(path)!r} not found')
    try:
        nusc_map = NuScenesMap(dataroot=str(dataroot), map_name=location)
    except (KeyError, ValueError, AssertionError) as err:
        raise DataError(f'nuScenes map expansion {str(path)!r} is malformed: {err!r}') from err

    dividers = tuple(_divider(nusc_map, r, road=False) for r in nusc_map.lane_divider)
    dividers += tuple(_divider(nusc_map, r, road=True) for r in nusc_map.road_divider)
    crossings = tuple(_polygon_ring(nusc_map, r['polygon_token'])
                      for r in nusc_map.ped_crossing)
    drivable = tuple(_polygon_ring(nusc_map, r['polygon_token'])
                     for r in nusc_map.road_segment + nusc_map.lane)
    lanes = []
    for record in nusc_map.lane + nusc_map.lane_connector:
        token = record['token']
        if not nusc_map.arcline_path_3.get(token):
            continue  # a lane without a centre path cannot join the centerline graph
        links = nusc_map.connectivity.get(token, {'incoming': [], 'outgoing': []})
        lanes.append(Lane(token, _lane_centerline(nusc_map, token),
                          successors=tuple(links['outgoing']),
                          predecessors=tuple(links['incoming'])))
    return VectorMap(location, dividers, crossings, drivable, tuple(lanes))
