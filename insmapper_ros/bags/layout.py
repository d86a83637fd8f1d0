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
========================================  =================================  ========

Stamps: ``header.stamp`` is the sensor's own time and the bag log time is the same value.
Images have ``frame_id`` ``<cam>_optical`` and carry the source file's bytes unchanged;
camera_info has the image's stamp and frame. ``/tf_static`` is written once, at the first stamp
of the scene, with one ``base_link -> <cam>_optical`` transform per camera. ``/tf`` carries
``map -> base_link`` at every image and sample time (one message per distinct stamp). Ground
truth is in ``base_link``, stamped with the sample time.
"""

from __future__ import annotations

import numpy as np

from insmapper_ros import topics as names
from insmapper_ros.bags import BagWriter
from insmapper_ros.map_element import MapElement
from insmapper_ros.rig import CameraModel, Rig

IMAGE_TYPE = 'sensor_msgs/msg/CompressedImage'
CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
TF_TYPE = 'tf2_msgs/msg/TFMessage'
ELEMENTS_TYPE = 'insmapper_msgs/msg/MapElementArray'
MARKERS_TYPE = 'visualization_msgs/msg/MarkerArray'


class SceneBagWriter:
    """Writes one converted scene in the layout above.

    Args:
        writer: an open :class:`BagWriter`.
        cameras: ROS camera names to declare topics for.
        ground_truth: declare the two ground-truth topics.
    """

    def __init__(self, writer: BagWriter, cameras: tuple[str, ...],
                 ground_truth: bool = True) -> None:
        self.writer = writer
        self.types = writer.types
        for cam in cameras:
            writer.add_topic(names.image_topic(cam), IMAGE_TYPE, 'sensor')
            writer.add_topic(names.camera_info_topic(cam), CAMERA_INFO_TYPE, 'sensor')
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
