"""Topic and frame names: the bag layout, the node defaults (docs/spec/ros.md sections 2, 4)."""

from __future__ import annotations

BASE_FRAME = 'base_link'
MAP_FRAME = 'map'
TF_STATIC_TOPIC = '/tf_static'
TF_TOPIC = '/tf'
CLOCK_TOPIC = '/clock'
GT_ELEMENTS_TOPIC = '/ground_truth/map_elements'
GT_MARKERS_TOPIC = '/ground_truth/markers'
IMAGE_TOPIC_FORMAT = '/cameras/{camera}/image_rect'
COMPRESSED_IMAGE_TOPIC_FORMAT = '/cameras/{camera}/image_rect/compressed'
CAMERA_INFO_TOPIC_FORMAT = '/cameras/{camera}/camera_info'


def optical_frame(camera: str) -> str:
    """TF frame id of a camera's optical frame, ``<camera>_optical``."""
    return f'{camera}_optical'


def image_topic(camera: str, compressed: bool = True) -> str:
    """Image topic of a camera, compressed (``.../image_rect/compressed``) or raw."""
    fmt = COMPRESSED_IMAGE_TOPIC_FORMAT if compressed else IMAGE_TOPIC_FORMAT
    return fmt.format(camera=camera)


def camera_info_topic(camera: str) -> str:
    """CameraInfo topic of a camera."""
    return CAMERA_INFO_TOPIC_FORMAT.format(camera=camera)
