"""The converted-scene bag layout (docs/spec/ros.md section 4), one function per message type.

Topics (``<cam>`` = ROS camera name, e.g. ``cam_front`` or ``ring_front_center``):

========================================  =================================  ========
topic                                     type                               QoS
========================================  =================================  ========
``/cameras/<cam>/image_rect/compressed``  sensor_msgs/msg/CompressedImage    sensor
``/cameras/<cam>/camera_info``            sensor_msgs/msg/CameraInfo         sensor
``/tf_static``                            tf2_msgs/msg/TFMessage             latched
``/tf``                                   tf2_msgs/msg/TFMessage             reliable
``/ground_truth/map_elements``            insmapper_msgs/msg/MapElementArray reliable
``/ground_truth/markers``                 visualization_msgs/msg/MarkerArray reliable
``/cameras/<cam>/depth`` (optional)       sensor_msgs/msg/CompressedImage    sensor
========================================  =================================  ========

Stamps: ``header.stamp`` is the sensor's own time and the bag log time is the same value.
Images have ``frame_id`` ``<cam>_optical`` and carry the source file's bytes unchanged;
camera_info has the image's stamp and frame. ``/tf_static`` is written once, at the first stamp
of the scene, with one ``base_link -> <cam>_optical`` transform per camera. ``/tf`` carries
``map -> base_link`` at every image and sample time (one message per distinct stamp). Ground
truth is in ``base_link``, stamped with the sample time.

Depth (``insmapper make-worlds --depth``, for depth supervision in training; the node, the
replay's synchroniser and evaluation never read it): per camera and image, the rendered depth
(metres along the optical axis, :mod:`insmapper_ros.render.renderer`) min-pooled over blocks of
``block`` x ``block`` image pixels (:func:`pool_depth`; the last row and column of blocks may be
cut by the image edge), as a 16-bit one-channel PNG in millimetres, 0 = no surface (sky, far
haze) or beyond 65.535 m, format :data:`DEPTH_FORMAT`, stamped and framed like the image. The
block follows from the sizes (:func:`depth_block`): ``ceil(H / block) x ceil(W / block)``.
"""

from __future__ import annotations

import numpy as np

from insmapper_ros import topics as names
from insmapper_ros.bags import BagWriter
from insmapper_ros.errors import DataError, InputError
from insmapper_ros.map_element import MapElement
from insmapper_ros.rig import CameraModel, Rig

IMAGE_TYPE = 'sensor_msgs/msg/CompressedImage'
CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
TF_TYPE = 'tf2_msgs/msg/TFMessage'
ELEMENTS_TYPE = 'insmapper_msgs/msg/MapElementArray'
MARKERS_TYPE = 'visualization_msgs/msg/MarkerArray'
DEPTH_FORMAT = '16UC1; png compressed'  # image_transport's name for a 16-bit PNG
DEPTH_MAX_MM = 65535


class SceneBagWriter:
    """Writes one converted scene in the layout above.

    Args:
        writer: an open :class:`BagWriter`.
        cameras: ROS camera names to declare topics for.
        ground_truth: declare the two ground-truth topics.
        depth: declare a depth topic per camera (:meth:`depth`).
    """

    def __init__(self, writer: BagWriter, cameras: tuple[str, ...],
                 ground_truth: bool = True, depth: bool = False) -> None:
        self.writer = writer
        self.types = writer.types
        for cam in cameras:
            writer.add_topic(names.image_topic(cam), IMAGE_TYPE, 'sensor')
            writer.add_topic(names.camera_info_topic(cam), CAMERA_INFO_TYPE, 'sensor')
            if depth:
                writer.add_topic(names.depth_topic(cam), IMAGE_TYPE, 'sensor')
        writer.add_topic(names.TF_STATIC_TOPIC, TF_TYPE, 'latched')
        writer.add_topic(names.TF_TOPIC, TF_TYPE, 'reliable')
        if ground_truth:
            writer.add_topic(names.GT_ELEMENTS_TOPIC, ELEMENTS_TYPE, 'reliable')
            writer.add_topic(names.GT_MARKERS_TOPIC, MARKERS_TYPE, 'reliable')
        self._pose_stamps: set[int] = set()

    def static_tf(self, rig: Rig, stamp_ns: int) -> None:
        """``/tf_static``: ``base_link -> <cam>_optical`` for every camera of the rig."""
        from msg_conversions.transform import matrix_to_transform_stamped, transforms_to_tf_message

        stamped = [matrix_to_transform_stamped(c.base_from_optical, names.BASE_FRAME,
                                               c.optical_frame, stamp_ns, self.types)
                   for c in rig.cameras]
        self.writer.write(names.TF_STATIC_TOPIC, stamp_ns,
                          transforms_to_tf_message(stamped, self.types))

    def pose(self, stamp_ns: int, map_from_base: np.ndarray) -> bool:
        """``/tf``: ``map -> base_link`` at ``stamp_ns``; once per stamp. True when written."""
        from msg_conversions.transform import matrix_to_transform_stamped, transforms_to_tf_message

        if stamp_ns in self._pose_stamps:
            return False
        self._pose_stamps.add(stamp_ns)
        stamped = matrix_to_transform_stamped(map_from_base, names.MAP_FRAME, names.BASE_FRAME,
                                              stamp_ns, self.types)
        self.writer.write(names.TF_TOPIC, stamp_ns,
                          transforms_to_tf_message([stamped], self.types))
        return True

    def image(self, camera: str, stamp_ns: int, data: bytes, fmt: str = 'jpeg') -> None:
        """Compressed image: the encoded bytes passed through, frame ``<cam>_optical``."""
        from msg_conversions.image import encoded_to_compressed_msg

        msg = encoded_to_compressed_msg(data, self.types, stamp_ns,
                                        names.optical_frame(camera), fmt)
        self.writer.write(names.image_topic(camera), stamp_ns, msg)

    def depth(self, camera: str, stamp_ns: int, depth_m: np.ndarray, block: int) -> None:
        """Depth image of a camera (module docstring), at the image's stamp and frame.

        Args:
            camera: ROS camera name (its depth topic must be declared: ``depth=True``).
            stamp_ns: the image's stamp.
            depth_m: (H, W) full-resolution depth, metres, 0 = none.
            block: pooling block, image pixels.
        """
        from msg_conversions.image import encoded_to_compressed_msg

        msg = encoded_to_compressed_msg(encode_depth(depth_m, block), self.types, stamp_ns,
                                        names.optical_frame(camera), format_text=DEPTH_FORMAT)
        self.writer.write(names.depth_topic(camera), stamp_ns, msg)

    def camera_info(self, camera: CameraModel, stamp_ns: int) -> None:
        """CameraInfo of a rectified camera at the image's stamp and frame."""
        from msg_conversions.camera_info import intrinsics_to_camera_info_msg

        msg = intrinsics_to_camera_info_msg(camera.intrinsics, camera.width, camera.height,
                                            self.types, stamp_ns, camera.optical_frame)
        self.writer.write(names.camera_info_topic(camera.name), stamp_ns, msg)

    def ground_truth(self, stamp_ns: int, elements: list[MapElement]) -> None:
        """Ground truth elements and their markers, ``base_link``, at the sample time."""
        from msg_conversions.map_elements import elements_to_markers, elements_to_msg

        self.writer.write(names.GT_ELEMENTS_TOPIC, stamp_ns,
                          elements_to_msg(elements, self.types, stamp_ns, names.BASE_FRAME))
        self.writer.write(names.GT_MARKERS_TOPIC, stamp_ns,
                          elements_to_markers(elements, self.types, stamp_ns, names.BASE_FRAME))


def pool_depth(depth_m: np.ndarray, block: int) -> np.ndarray:
    """(H, W) depth -> (ceil(H / block), ceil(W / block)): the nearest valid depth per block.

    The minimum keeps the nearest surface of a block (MapTRv2 / BEVDepth pool LiDAR depth the
    same way); a block without any depth > 0 gets 0.

    Raises:
        InputError: for a block < 1 or a depth image that is not 2-D.
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    if block < 1 or depth.ndim != 2:
        raise InputError(f'pool_depth needs a 2-D depth and a block >= 1, got shape '
                         f'{depth.shape} and block {block}')
    rows, cols = -(-depth.shape[0] // block), -(-depth.shape[1] // block)
    padded = np.full((rows * block, cols * block), np.inf, dtype=np.float32)
    padded[:depth.shape[0], :depth.shape[1]] = np.where(depth > 0, depth, np.inf)
    # (rows * block, cols * block) -> (rows, block, cols, block) -> min over each block
    pooled = padded.reshape(rows, block, cols, block).min(axis=(1, 3))
    return np.where(np.isfinite(pooled), pooled, 0.0).astype(np.float32)


def encode_depth(depth_m: np.ndarray, block: int) -> bytes:
    """(H, W) depth in metres -> the layout's 16-bit PNG in millimetres, pooled by ``block``.

    Raises:
        InputError: as :func:`pool_depth`.
    """
    import cv2

    millimetres = np.round(pool_depth(depth_m, block) * 1000.0)
    millimetres[millimetres > DEPTH_MAX_MM] = 0  # beyond 65.535 m: dropped
    ok, encoded = cv2.imencode('.png', millimetres.astype(np.uint16))
    if not ok:
        raise InputError(f'OpenCV could not encode a {millimetres.shape} depth image')
    return encoded.tobytes()


def decode_depth_mm(data: bytes) -> np.ndarray:
    """The layout's depth PNG -> (h, w) uint16 millimetres, 0 = none.

    Raises:
        DataError: for data that is not a one-channel 16-bit PNG.
    """
    import cv2

    depth = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise DataError(f'depth image ({len(data)} bytes) does not decode as a PNG')
    if depth.dtype != np.uint16 or depth.ndim != 2:
        raise DataError(f'depth image ({len(data)} bytes) is {depth.dtype} of shape '
                        f'{depth.shape}, not a one-channel 16-bit PNG')
    return depth


def depth_block(image_hw: tuple[int, int], depth_hw: tuple[int, int]) -> int:
    """The pooling block that gives a ``depth_hw`` depth image of an ``image_hw`` image.

    Raises:
        DataError: when no block gives those sizes (not a depth image of that camera).
    """
    height, width = image_hw
    for block in range(1, max(height, width) + 1):
        if (-(-height // block), -(-width // block)) == tuple(depth_hw):
            return block
    raise DataError(f'a {depth_hw[0]} x {depth_hw[1]} depth image is no block pooling of a '
                    f'{height} x {width} image')


def jpeg_problem(data: bytes) -> str | None:
    """Why ``data`` is not a decodable JPEG (or PNG), or None when it is fine.

    Checks the start / end markers and decodes at 1/8 scale (cheap) to catch corrupt streams.
    """
    import cv2

    if data[:2] == b'\xff\xd8':
        if b'\xff\xd9' not in data[-16:]:  # some encoders pad after EOI
            return 'JPEG end marker missing (truncated file)'
    elif data[:8] != b'\x89PNG\r\n\x1a\n':
        return f'not a JPEG or PNG (starts with {data[:4].hex()})'
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8)
    if decoded is None:
        return 'OpenCV cannot decode it'
    return None


def image_format(data: bytes) -> str:
    """``'jpeg'`` or ``'png'`` from the magic bytes."""
    return 'png' if data[:8] == b'\x89PNG\r\n\x1a\n' else 'jpeg'
