"""Topic and frame names: the bag layout, the node defaults (docs/spec/ros.md sections 2, 4).

The one home of the per-camera topic layout: formatting a camera's topics
(:func:`image_topic`, :func:`camera_info_topic`), parsing the camera back out of one
(:func:`camera_of_topic`, :func:`image_cameras`) and the optical frame name
(:func:`optical_frame`).
"""

from __future__ import annotations

from collections.abc import Iterable

BASE_FRAME = 'base_link'
MAP_FRAME = 'map'
TF_STATIC_TOPIC = '/tf_static'
TF_TOPIC = '/tf'
CLOCK_TOPIC = '/clock'
GT_ELEMENTS_TOPIC = '/ground_truth/map_elements'
GT_MARKERS_TOPIC = '/ground_truth/markers'
IMAGE_TOPIC_FORMAT = '/cameras/{camera}/image_rect'
COMPRESSED_SUFFIX = '/compressed'
COMPRESSED_IMAGE_TOPIC_FORMAT = IMAGE_TOPIC_FORMAT + COMPRESSED_SUFFIX
CAMERA_INFO_TOPIC_FORMAT = '/cameras/{camera}/camera_info'
DEPTH_TOPIC_FORMAT = '/cameras/{camera}/depth'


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


def depth_topic(camera: str) -> str:
    """Rendered depth topic of a camera (training bags only; the node never reads it)."""
    return DEPTH_TOPIC_FORMAT.format(camera=camera)


def camera_of_topic(topic: str) -> str | None:
    """The camera of a per-camera topic, ``/cameras/<camera>/...`` -> ``<camera>``, else None."""
    parts = topic.split('/')
    if len(parts) >= 4 and parts[0] == '' and parts[1] == 'cameras' and parts[2]:
        return parts[2]
    return None


def image_cameras(topics: Iterable[str]) -> dict[str, str]:
    """Image topic -> camera for the image topics (raw or compressed) among ``topics``."""
    out = {}
    for topic in topics:
        camera = camera_of_topic(topic)
        if camera is not None and topic in (image_topic(camera, True),
                                            image_topic(camera, False)):
            out[topic] = camera
    return out
