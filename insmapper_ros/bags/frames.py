"""Reading camera sets, calibration and map elements from recorded bags.

:func:`read_rig` (calibration from ``camera_info`` and ``/tf_static``), :func:`read_ground_truth`
(map elements of a topic) and :func:`read_frames`, which groups camera images into one set per
sample for training and evaluation. A missing or malformed bag raises :class:`DataError` naming
the path.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import Reader

from insmapper_ros import topics as names
from insmapper_ros.bags.reader import (
    decoded_messages,
    default_types,
    iter_messages,
    open_reader,
)
from insmapper_ros.errors import CalibrationError, DataError
from insmapper_ros.map_element import MapElement
from insmapper_ros.rig import NUSCENES_CAMERAS, CameraModel, Rig

__all__ = ['BagFrame', 'expand_bags', 'read_frames', 'read_ground_truth', 'read_rig']


def expand_bags(paths: Iterable[Path]) -> list[Path]:
    """Bag directories (with ``metadata.yaml``) as given, folders of bags expanded (sorted).

    Raises:
        DataError: for a path that is neither a bag nor a folder holding bags.
    """
    out: list[Path] = []
    for path in paths:
        if (path / 'metadata.yaml').is_file():
            out.append(path)
            continue
        inner = sorted(p.parent for p in path.glob('*/metadata.yaml')) if path.is_dir() else []
        if not inner:
            raise DataError(f'{str(path)!r} is neither a bag (metadata.yaml) nor a folder of bags')
        out.extend(inner)
    return out


def _stamp_ns(msg: Any) -> int:
    from msg_conversions.time import stamp_to_ns

    return stamp_to_ns(msg.header.stamp)


def read_ground_truth(bag: str | Path,
                      topic: str = names.GT_ELEMENTS_TOPIC) -> dict[int, list[MapElement]]:
    """Ground truth per sample: header stamp (ns) -> elements in ``base_link``."""
    from msg_conversions.map_elements import msg_to_elements

    return {_stamp_ns(m.msg): msg_to_elements(m.msg) for m in iter_messages(bag, [topic])}


def _camera_of(topic: str) -> str | None:
    """``/cameras/<cam>/image_rect[/compressed]`` or ``.../camera_info`` -> ``<cam>``."""
    parts = topic.split('/')
    if len(parts) >= 4 and parts[1] == 'cameras':
        return parts[2]
    return None


def _is_image_topic(topic: str) -> bool:
    return _camera_of(topic) is not None and '/image_rect' in topic


def read_rig(bag: str | Path, cameras: Iterable[str] | None = None, name: str = 'bag') -> Rig:
    """The rig recorded in a bag.

    Intrinsics come from the first camera_info of each camera, ``base_link <- <cam>_optical``
    is composed from ``/tf_static``.

    Args:
        bag: bag directory.
        cameras: camera order; default: every camera with camera_info, in the nuScenes or
            AV2 ring model order, others after them sorted by name.
        name: rig name.

    Raises:
        CalibrationError: when a camera has no camera_info or no transform chain to base_link.
    """
    from msg_conversions.camera_info import camera_info_to_intrinsics
    from msg_conversions.errors import ConversionError
    from msg_conversions.transform import StaticTransformStore

    store = StaticTransformStore()
    infos: dict[str, Any] = {}
    reader = open_reader(bag)
    try:
        info_topics = [c.topic for c in reader.connections if c.topic.endswith('/camera_info')]
        for m in decoded_messages(reader, bag, [names.TF_STATIC_TOPIC, *info_topics],
                          default_types().typestore):
            if m.topic == names.TF_STATIC_TOPIC:
                store.add_tf_message(m.msg)
            elif _camera_of(m.topic) not in infos:
                infos[_camera_of(m.topic)] = m.msg
    finally:
        reader.close()
    from insmapper_ros.data.builtin_rigs import AV2_RING_CAMERAS

    rank = {c: i for i, c in enumerate(NUSCENES_CAMERAS + AV2_RING_CAMERAS)}
    order = (list(cameras) if cameras is not None
             else sorted(infos, key=lambda c: (rank.get(c, len(rank)), c)))
    models = []
    for cam in order:
        if cam not in infos:
            raise CalibrationError(f'bag {str(bag)!r} has no camera_info for camera {cam!r}; '
                                   f'cameras: {sorted(infos)}')
        try:
            intr = camera_info_to_intrinsics(infos[cam])
            base_from_optical = store.lookup(names.BASE_FRAME, names.optical_frame(cam))
        except ConversionError as err:
            raise CalibrationError(f'bag {str(bag)!r}, camera {cam!r}: {err}') from err
        models.append(CameraModel(cam, intr.matrix, intr.width, intr.height, base_from_optical))
    return Rig(name, tuple(models))


@dataclass(frozen=True)
class BagFrame:
    """One synchronised camera set of a bag, with what training and evaluation need.

    Attributes:
        stamp_ns: the sample time: the matched ground truth's stamp, else the earliest image
            stamp of the set.
        images: camera -> image message (``CompressedImage`` or ``Image``), as recorded.
        image_stamps_ns: camera -> the image's header stamp.
        map_from_base: (4, 4) ``map <- base_link`` from ``/tf`` at ``stamp_ns`` (nearest
            recorded one), or None when the bag has no ``/tf``.
        ground_truth: elements in ``base_link`` for this sample, or None (e.g. a sweep).
        camera_infos: camera -> the latest ``CameraInfo`` logged at or before its image (the
            converters write it with the image's stamp); a camera without one is absent.
    """

    stamp_ns: int
    images: dict[str, Any]
    image_stamps_ns: dict[str, int]
    map_from_base: np.ndarray | None = None
    ground_truth: list[MapElement] | None = field(default=None)
    camera_infos: dict[str, Any] = field(default_factory=dict)

    def rgb(self, camera: str) -> np.ndarray:
        """Decode one camera's image to (H, W, 3) uint8 RGB."""
        from msg_conversions.image import image_msg_to_rgb

        return image_msg_to_rgb(self.images[camera])

    def intrinsics(self, camera: str) -> np.ndarray:
        """(3, 3) float64 K of one camera from its camera_info.

        Raises:
            CalibrationError: when the frame has no (valid) camera_info for ``camera``.
        """
        from msg_conversions.camera_info import camera_info_to_intrinsics
        from msg_conversions.errors import ConversionError

        if camera not in self.camera_infos:
            raise CalibrationError(f'no camera_info for camera {camera!r} at or before its '
                                   f'image; cameras with one: {sorted(self.camera_infos)}')
        try:
            return camera_info_to_intrinsics(self.camera_infos[camera]).matrix
        except ConversionError as err:
            raise CalibrationError(f'camera {camera!r}: {err}') from err


def read_frames(bag: str | Path, cameras: Iterable[str] | None = None, slop_s: float = 0.06,
                gt_window_s: float = 0.1) -> Iterator[BagFrame]:
    """Group a bag's images (with their camera_info) into one set per sample, in time order.

    Images are taken in stamp order, the newest per camera kept; a set is emitted as soon as
    every camera has one and they span at most ``slop_s`` (the node's rule, docs/spec/ros.md
    section 3); its images are then consumed. Each set is matched to the ground truth whose
    stamp lies in ``[earliest - gt_window_s, latest]`` (nuScenes: the LIDAR_TOP sample time
    7-49 ms before the images), closest first; each ground truth goes to one set only, the first
    in time (with 12 Hz sweeps the next set is also within the window). One pass in log order:
    a sample's ground truth and ``/tf`` must be logged no later than its last image, as the
    converters write them.

    Args:
        bag: bag directory.
        cameras: the cameras a set needs; default: every camera with an image topic.
        slop_s: largest stamp spread of a set, seconds.
        gt_window_s: how long before the set's first image its ground truth may be stamped.

    Raises:
        DataError: when the bag has no image topics (or none of ``cameras``).
    """
    from msg_conversions.map_elements import msg_to_elements
    from msg_conversions.transform import transform_to_matrix

    reader = open_reader(bag)
    try:
        yield from _group_frames(reader, bag, cameras, slop_s, gt_window_s,
                                 msg_to_elements, transform_to_matrix)
    finally:
        reader.close()


def _group_frames(reader: Reader, bag: str | Path, cameras: Iterable[str] | None,
                  slop_s: float, gt_window_s: float, msg_to_elements: Any,
                  transform_to_matrix: Any) -> Iterator[BagFrame]:
    """One pass in log order; ground truth and /tf precede the images of their sample."""
    all_topics = [c.topic for c in reader.connections]
    # One image topic per camera: the compressed one when a bag has both transports.
    by_camera: dict[str, str] = {}
    for t in sorted(all_topics, key=lambda t: not t.endswith('/compressed')):
        if _is_image_topic(t):
            by_camera.setdefault(_camera_of(t), t)
    wanted = set(cameras) if cameras is not None else set(by_camera)
    image_topics = [t for c, t in by_camera.items() if c in wanted]
    if not image_topics or {_camera_of(t) for t in image_topics} != wanted:
        raise DataError(f'bag {str(bag)!r} lacks image topics for cameras {sorted(wanted)}; '
                        f'has {image_topics}')
    slop_ns, window_ns = int(slop_s * 1e9), int(gt_window_s * 1e9)
    gt: dict[int, list[MapElement]] = {}
    pose_stamps: list[int] = []
    poses: list[np.ndarray] = []
    latest: dict[str, tuple[int, Any]] = {}
    infos: dict[str, Any] = {}
    claimed: set[int] = set()
    info_topics = [names.camera_info_topic(c) for c in wanted]
    topics = [*image_topics, *info_topics, names.GT_ELEMENTS_TOPIC, names.TF_TOPIC]
    for m in decoded_messages(reader, bag, topics, default_types().typestore):
        if m.topic in info_topics:
            infos[_camera_of(m.topic)] = m.msg
            continue
        if m.topic == names.GT_ELEMENTS_TOPIC:
            gt[_stamp_ns(m.msg)] = msg_to_elements(m.msg)
            continue
        if m.topic == names.TF_TOPIC:
            for t in m.msg.transforms:
                if (t.header.frame_id, t.child_frame_id) == (names.MAP_FRAME, names.BASE_FRAME):
                    pose_stamps.append(_stamp_ns(t))
                    poses.append(transform_to_matrix(t))
            continue
        latest[_camera_of(m.topic)] = (_stamp_ns(m.msg), m.msg)
        if len(latest) < len(wanted):
            continue
        stamps = [s for s, _ in latest.values()]
        if max(stamps) - min(stamps) > slop_ns:
            continue
        stamp = min(stamps)
        near = [g for g in gt if stamp - window_ns <= g <= max(stamps) and g not in claimed]
        matched = min(near, key=lambda g: abs(g - stamp)) if near else None
        if matched is not None:
            claimed.add(matched)
            stamp = matched
        pose = None
        if pose_stamps:
            pose = poses[int(np.argmin(np.abs(np.asarray(pose_stamps) - stamp)))]
        yield BagFrame(stamp, {c: msg for c, (_, msg) in latest.items()},
                       {c: s for c, (s, _) in latest.items()}, pose,
                       gt.get(matched) if matched is not None else None,
                       {c: infos[c] for c in latest if c in infos})
        latest = {}
