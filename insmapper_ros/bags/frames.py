"""Reading camera sets, calibration and map elements from recorded bags.

:func:`read_rig` (calibration from ``camera_info`` and ``/tf_static``),
:func:`read_map_elements` (the map elements of any topic, e.g. recorded predictions),
:func:`read_ground_truth` (the bag's own ground truth) and :func:`read_frames`, which groups
camera images into sets by the node's synchroniser for training and evaluation. A missing or
malformed bag raises :class:`DataError` naming the path.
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
from insmapper_ros.online.sync import DEFAULT_SLOP_S, SyncConfig, Synchronizer
from insmapper_ros.rig import CameraModel, Rig, default_camera_order

__all__ = ['BagFrame', 'expand_bags', 'read_frames', 'read_ground_truth', 'read_map_elements',
           'read_rig']


def expand_bags(paths: Iterable[Path]) -> list[Path]:
    """Bag directories (with ``metadata.yaml``) as given, folders of bags expanded (sorted).

    A folder's hidden entries (``.name``, e.g. the ``.<bag>.partial-<pid>`` folder an atomic
    :class:`~insmapper_ros.bags.BagWriter` writes into) are not bags of that folder.

    Raises:
        DataError: for a path that is neither a bag nor a folder holding bags.
    """
    out: list[Path] = []
    for path in paths:
        if (path / 'metadata.yaml').is_file():
            out.append(path)
            continue
        inner = (sorted(p.parent for p in path.glob('*/metadata.yaml')
                        if not p.parent.name.startswith('.')) if path.is_dir() else [])
        if not inner:
            raise DataError(f'{str(path)!r} is neither a bag (metadata.yaml) nor a folder of bags')
        out.extend(inner)
    return out


def _stamp_ns(msg: Any) -> int:
    from msg_conversions.time import stamp_to_ns

    return stamp_to_ns(msg.header.stamp)


def read_map_elements(bag: str | Path, topic: str) -> dict[int, list[MapElement]]:
    """The ``MapElementArray`` messages of one topic: header stamp (ns) -> elements.

    Args:
        bag: bag directory.
        topic: e.g. the node's recorded ``/insmapper_node/map_elements`` (predictions) or
            ``/ground_truth/map_elements``.

    Returns:
        Elements per message stamp, in the message's frame (``base_link``); empty when the
        topic has no messages.
    """
    from msg_conversions.map_elements import msg_to_elements

    return {_stamp_ns(m.msg): msg_to_elements(m.msg) for m in iter_messages(bag, [topic])}


def read_ground_truth(bag: str | Path) -> dict[int, list[MapElement]]:
    """Ground truth per sample (``/ground_truth/map_elements``): stamp (ns) -> elements."""
    return read_map_elements(bag, names.GT_ELEMENTS_TOPIC)


def read_rig(bag: str | Path, cameras: Iterable[str] | None = None, name: str = 'bag') -> Rig:
    """The rig recorded in a bag.

    Intrinsics come from the first camera_info of each camera, ``base_link <- <cam>_optical``
    is composed from ``/tf_static``.

    Args:
        bag: bag directory.
        cameras: camera order; default: every camera with camera_info, in
            :func:`~insmapper_ros.rig.default_camera_order`.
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
        info_topics = [c.topic for c in reader.connections
                       if (cam := names.camera_of_topic(c.topic)) is not None
                       and c.topic == names.camera_info_topic(cam)]
        for m in decoded_messages(reader, bag, [names.TF_STATIC_TOPIC, *info_topics],
                          default_types().typestore):
            if m.topic == names.TF_STATIC_TOPIC:
                store.add_tf_message(m.msg)
            elif names.camera_of_topic(m.topic) not in infos:
                infos[names.camera_of_topic(m.topic)] = m.msg
    finally:
        reader.close()
    order = list(cameras) if cameras is not None else default_camera_order(infos)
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
        stamp_ns: the sample time: the matched ground truth's stamp, else ``set_stamp_ns``.
        set_stamp_ns: the set stamp the node gives this set (and its outputs): the reference
            camera's image stamp (:class:`~insmapper_ros.online.sync.Synchronizer`).
        images: camera -> image message (``CompressedImage`` or ``Image``), as recorded.
        image_stamps_ns: camera -> the image's header stamp.
        map_from_base: (4, 4) ``map <- base_link`` from ``/tf`` at ``stamp_ns`` (nearest
            recorded one), or None when the bag has no ``/tf``.
        ground_truth: elements in ``base_link`` for this sample, or None (e.g. a sweep).
        camera_infos: camera -> the latest ``CameraInfo`` logged at or before its image (the
            converters write it with the image's stamp); a camera without one is absent.
    """

    stamp_ns: int
    set_stamp_ns: int
    images: dict[str, Any]
    image_stamps_ns: dict[str, int]
    map_from_base: np.ndarray | None = None
    ground_truth: list[MapElement] | None = field(default=None)
    camera_infos: dict[str, Any] = field(default_factory=dict)

    def rgb(self, camera: str, min_size: tuple[int, int] | None = None) -> np.ndarray:
        """Decode one camera's image to (H, W, 3) uint8 RGB.

        ``min_size`` allows a reduced JPEG decode
        (:func:`msg_conversions.image.compressed_to_rgb`); None decodes at full size.
        """
        from msg_conversions.image import DEFAULT_MAX_PIXELS, image_msg_to_rgb

        return image_msg_to_rgb(self.images[camera], DEFAULT_MAX_PIXELS, min_size)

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


def read_frames(bag: str | Path, cameras: Iterable[str] | None = None,
                slop_s: float = DEFAULT_SLOP_S, gt_window_s: float = 0.1) -> Iterator[BagFrame]:
    """Group a bag's images (with their camera_info) into camera sets by the node's rule.

    The images go, in log order, through the node's own
    :class:`~insmapper_ros.online.sync.Synchronizer` (same cameras, slop and queue; the first
    camera is the reference), so training and evaluation see exactly the sets the node forms
    when the bag is replayed (docs/spec/ros.md section 3), stamped alike (``set_stamp_ns``).
    Each set is then matched to the ground truth whose stamp lies in
    ``[earliest - gt_window_s, latest]`` of the set's image stamps (nuScenes: the LIDAR_TOP
    sample time 7-49 ms before the images), closest to the set stamp first; each ground truth
    goes to one set only, the first in time (with 12 Hz sweeps the next set is also within the
    window). One pass in log order: a sample's ground truth and ``/tf`` must be logged no later
    than its last image, as the converters write them.

    Args:
        bag: bag directory.
        cameras: the cameras of a set, reference first; default: every camera with an image
            topic, in :func:`~insmapper_ros.rig.default_camera_order` (the order
            :func:`read_rig` and the replay use).
        slop_s: largest stamp spread of a set, seconds (the node's ``sync.slop_s``).
        gt_window_s: how long before the set's first image its ground truth may be stamped.

    Yields:
        The sets in the order the synchroniser emits them (increasing set stamps).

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


def _image_topic_per_camera(topics: Iterable[str]) -> dict[str, str]:
    """Camera -> its image topic; the compressed one when a bag has both transports."""
    by_camera: dict[str, str] = {}
    found = names.image_cameras(topics)
    for topic in sorted(found, key=lambda t: not t.endswith(names.COMPRESSED_SUFFIX)):
        by_camera.setdefault(found[topic], topic)
    return by_camera


def _group_frames(reader: Reader, bag: str | Path, cameras: Iterable[str] | None,
                  slop_s: float, gt_window_s: float, msg_to_elements: Any,
                  transform_to_matrix: Any) -> Iterator[BagFrame]:
    """One pass in log order; ground truth and /tf precede the images of their sample."""
    by_camera = _image_topic_per_camera(c.topic for c in reader.connections)
    order = tuple(cameras) if cameras is not None else default_camera_order(by_camera)
    if not order or any(c not in by_camera for c in order):
        raise DataError(f'bag {str(bag)!r} lacks image topics for cameras {sorted(order)}; '
                        f'has {sorted(by_camera.values())}')
    sync = Synchronizer(SyncConfig(order, slop_s))
    window_ns = int(gt_window_s * 1e9)
    image_topics = {by_camera[c]: c for c in order}
    info_topics = {names.camera_info_topic(c): c for c in order}
    gt: dict[int, list[MapElement]] = {}
    pose_stamps: list[int] = []
    poses: list[np.ndarray] = []
    infos: dict[str, Any] = {}
    claimed: set[int] = set()
    topics = [*image_topics, *info_topics, names.GT_ELEMENTS_TOPIC, names.TF_TOPIC]
    for m in decoded_messages(reader, bag, topics, default_types().typestore):
        if m.topic in info_topics:
            infos[info_topics[m.topic]] = m.msg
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
        camera = image_topics[m.topic]
        # The payload keeps the camera_info logged at or before this image.
        synced = sync.add(camera, _stamp_ns(m.msg), (m.msg, infos.get(camera)), m.log_time_ns)
        if synced is None:
            continue
        first, last = min(synced.stamps_ns), max(synced.stamps_ns)
        near = [g for g in gt if first - window_ns <= g <= last and g not in claimed]
        matched = min(near, key=lambda g: (abs(g - synced.stamp_ns), g)) if near else None
        stamp = synced.stamp_ns
        if matched is not None:
            claimed.add(matched)
            stamp = matched
        pose = None
        if pose_stamps:
            pose = poses[int(np.argmin(np.abs(np.asarray(pose_stamps) - stamp)))]
        payloads = dict(zip(synced.cameras, synced.messages, strict=True))
        yield BagFrame(
            stamp_ns=stamp, set_stamp_ns=synced.stamp_ns,
            images={c: msg for c, (msg, _) in payloads.items()},
            image_stamps_ns=dict(zip(synced.cameras, synced.stamps_ns, strict=True)),
            map_from_base=pose, ground_truth=gt.get(matched) if matched is not None else None,
            camera_infos={c: info for c, (_, info) in payloads.items() if info is not None})
