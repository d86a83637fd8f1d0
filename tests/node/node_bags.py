"""A tiny two-camera scene bag in the converted-scene layout (docs/spec/ros.md section 4)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from insmapper_ros.bags import BagWriter
from msg_conversions.camera_info import intrinsics_to_camera_info_msg
from msg_conversions.image import rgb_to_compressed_msg
from msg_conversions.transform import matrix_to_transform_stamped, transforms_to_tf_message
from msg_conversions.types import rosbags_types

CAMS = ('cam_front', 'cam_back')
OFFSETS_NS = {'cam_front': 15_000_000, 'cam_back': 40_000_000}  # nuScenes-like firing
W, H = 48, 32
K = np.array([[30.0, 0.0, 24.0], [0.0, 30.0, 16.0], [0.0, 0.0, 1.0]])
T0 = 1_600_000_000_000_000_000
PERIOD_NS = 100_000_000
# base_link <- optical: optical z forward (base +x or -x), x right, y down.
BASE_FROM_OPTICAL = {
    'cam_front': np.array([[0, 0, 1, 1.5], [-1, 0, 0, 0], [0, -1, 0, 1.6], [0, 0, 0, 1.0]]),
    'cam_back': np.array([[0, 0, -1, -0.5], [1, 0, 0, 0], [0, -1, 0, 1.6], [0, 0, 0, 1.0]]),
}


def frame_stamps(frames: int) -> list[int]:
    """Reference camera (cam_front) stamp of each frame: the expected set stamps."""
    return [T0 + k * PERIOD_NS + OFFSETS_NS['cam_front'] for k in range(frames)]


def make_bag(path: Path, frames: int = 5, corrupt: tuple[int, str] | None = None) -> Path:
    """Write the bag: /tf_static once, then per frame image + camera_info per camera.

    ``corrupt`` = (frame, camera) replaces that image's JPEG bytes with garbage.
    """
    types = rosbags_types()
    rng = np.random.default_rng(0)
    with BagWriter(path, types) as bag:
        bag.add_topic('/tf_static', 'tf2_msgs/msg/TFMessage', 'latched')
        for cam in CAMS:
            bag.add_topic(f'/cameras/{cam}/image_rect/compressed',
                          'sensor_msgs/msg/CompressedImage', 'sensor')
            bag.add_topic(f'/cameras/{cam}/camera_info', 'sensor_msgs/msg/CameraInfo', 'sensor')
        tfs = [matrix_to_transform_stamped(BASE_FROM_OPTICAL[c], 'base_link', f'{c}_optical',
                                           T0, types) for c in CAMS]
        bag.write('/tf_static', T0, transforms_to_tf_message(tfs, types))
        events = sorted((T0 + k * PERIOD_NS + OFFSETS_NS[c], c, k) for k in range(frames)
                        for c in CAMS)
        for stamp, cam, k in events:
            rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
            frame = f'{cam}_optical'
            bag.write(f'/cameras/{cam}/camera_info', stamp,
                      intrinsics_to_camera_info_msg(K, W, H, types, stamp, frame))
            image = rgb_to_compressed_msg(rgb, types, stamp, frame)
            if corrupt == (k, cam):
                image.data = np.frombuffer(b'\xff\xd8\xff not a jpeg', dtype=np.uint8)
            bag.write(f'/cameras/{cam}/image_rect/compressed', stamp, image)
    return path
