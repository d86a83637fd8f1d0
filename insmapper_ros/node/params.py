"""The node's parameters: names, defaults, descriptions, validation (docs/spec/ros.md section 2).

ROS-free, so the table and the validator are unit-tested without a ROS graph. The node declares
every entry of :data:`PARAMETERS` with its description and uses :func:`validate` as its on-set
callback; :func:`NodeParams.from_values` turns the declared values into one frozen config.

Only the ``output.*`` parameters may change while the node runs; the others shape the
subscriptions and the model, so setting them later is refused with that reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from insmapper_ros import topics as names
from insmapper_ros.devices import DEVICES, PRECISIONS
from insmapper_ros.errors import ConfigError
from insmapper_ros.online.sync import DEFAULT_MAX_LEAD_S, DEFAULT_SLOP_S
from insmapper_ros.rig import NUSCENES_CAMERAS
from msg_conversions.image import DEFAULT_MAX_PIXELS

TRANSPORTS = ('compressed', 'raw')
CALIBRATION_SOURCES = ('tf', 'file')
INPUT_QOS = ('sensor_data', 'reliable')


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter.

    Attributes:
        name: dotted parameter name.
        default: default value; its Python type is the parameter type.
        description: what it does, shown by ``ros2 param describe``.
        live: True if it may change while the node runs.
    """

    name: str
    default: Any
    description: str
    live: bool = False


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec('cameras', list(NUSCENES_CAMERAS),
              'Camera names in model order; the first is the reference whose stamp a set '
              'carries.'),
    ParamSpec('image_transport', 'compressed',
              "'compressed' (sensor_msgs/CompressedImage, JPEG or PNG) or 'raw' "
              '(sensor_msgs/Image).'),
    ParamSpec('image_topic_format', names.IMAGE_TOPIC_FORMAT,
              "Image topic with a '{camera}' placeholder; '/compressed' is appended for the "
              'compressed transport.'),
    ParamSpec('camera_info_topic_format', names.CAMERA_INFO_TOPIC_FORMAT,
              "CameraInfo topic with a '{camera}' placeholder."),
    ParamSpec('input.qos', 'sensor_data',
              "QoS of the image and CameraInfo subscriptions: 'sensor_data' (best effort, "
              "depth 5; connects to any publisher) or 'reliable' (depth 10; every image of a "
              'reliable publisher arrives, none of a best-effort one).'),
    ParamSpec('input.max_image_pixels', DEFAULT_MAX_PIXELS,
              'Largest CameraInfo width x height accepted; images are checked against their '
              'CameraInfo size from the JPEG / PNG header before decoding.'),
    ParamSpec('input.reduced_decode', True,
              'Decode JPEGs at 1/2, 1/4 or 1/8 of their size when that still covers twice the '
              'input of a letterbox model (intrinsics scaled to match; 1600x900 at 1/2 about 2x '
              'faster); false decodes at full size. Raw images, PNGs and MapTR models always '
              'decode at full size.'),
    ParamSpec('calibration.source', 'tf',
              "'tf': base_link <- <camera>_optical from /tf_static; 'file': calibration.file."),
    ParamSpec('calibration.file', '',
              'Rig calibration YAML (used when calibration.source is file).'),
    ParamSpec('frame_id', 'base_link', 'Frame of the outputs and the extrinsics target frame.'),
    ParamSpec('model.checkpoint', '',
              "Checkpoint path; '' uses the bundled checkpoint, or fresh weights of "
              'model.preset when none is bundled.'),
    ParamSpec('model.preset', 'small_lite',
              'Model preset name, or a model config YAML path, for fresh weights.'),
    ParamSpec('model.device', 'auto', "'auto', 'cpu' or 'cuda'."),
    ParamSpec('model.precision', 'auto',
              "'auto' (bf16 where the CPU / GPU has fast bf16, else fp32; the choice is logged "
              "and on /diagnostics), 'fp32', 'fp16' or 'bf16'."),
    ParamSpec('model.bev_frame', '',
              "Frame the model's BEV is centred in, for models that do not predict in "
              "base_link (MapTR's): '' = the model's default (MapTR: the nuScenes lidar pose), a "
              "TF frame (frame_id <- frame from /tf_static) or numbers 'x y z yaw_deg "
              "[pitch_deg roll_deg]' of frame_id <- bev. Outputs are always in frame_id."),
    ParamSpec('model.threads', 0,
              'CPU threads for inference (torch.set_num_threads); 0 keeps torch\'s default. '
              'On a small shared CPU 1 is often fastest (docs/model.md).'),
    ParamSpec('sync.slop_s', DEFAULT_SLOP_S,
              'Largest stamp span of a camera set in seconds.'),
    ParamSpec('sync.max_lead_s', DEFAULT_MAX_LEAD_S,
              'An image stamped more than this many seconds ahead of the other cameras is '
              'dropped and counted (future stamp); > sync.slop_s.'),
    ParamSpec('can_bus.odometry_topic', '',
              "nav_msgs/Odometry for MapTR's can_bus (rotation, velocity, patch angle); '' = "
              'not subscribed. Only models with the can_bus MLP use it (docs/node.md).'),
    ParamSpec('can_bus.imu_topic', '',
              "sensor_msgs/Imu for MapTR's can_bus (acceleration, rotation rate); '' = not "
              'subscribed.'),
    ParamSpec('can_bus.max_age_s', 0.5,
              'An odometry or IMU message stamped further than this from the camera set (s) '
              'is not used (its can_bus values stay zero); > 0.'),
    ParamSpec('output.score_threshold', 0.3,
              'Elements scoring below this are not published, in [0, 1].', live=True),
    ParamSpec('output.max_elements', 50, 'At most this many elements per output (>= 1).',
              live=True),
    ParamSpec('output.markers', True, 'Publish ~/markers as well as ~/map_elements.',
              live=True),
    ParamSpec('diagnostics.period_s', 1.0, 'Period of /diagnostics in seconds (> 0).'),
)

SPECS: dict[str, ParamSpec] = {p.name: p for p in PARAMETERS}


def typed_value(name: str, value: Any) -> Any:
    """``value`` of a known parameter ``name`` as the type of its default.

    An int given for a float parameter (a YAML ``0`` for ``0.0``) becomes that float; every other
    value is returned as it is.
    """
    if (isinstance(SPECS[name].default, float) and isinstance(value, int)
            and not isinstance(value, bool)):
        return float(value)
    return value


def _check_value(name: str, value: Any) -> str | None:
    """The reason ``value`` is invalid for ``name``, or None."""
    spec = SPECS.get(name)
    if spec is None:
        return f'unknown parameter {name!r}'
    expected = type(spec.default)
    value = typed_value(name, value)
    if expected is list:
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            return f'{name} must be a list of strings, got {value!r}'
    elif not isinstance(value, expected) or (expected is int and isinstance(value, bool)):
        return f'{name} must be {expected.__name__}, got {value!r}'
    if name == 'cameras':
        if not value or len(set(value)) != len(value) or not all(value):
            return f'cameras must be non-empty, unique names, got {list(value)!r}'
    elif name == 'image_transport' and value not in TRANSPORTS:
        return f'image_transport must be one of {TRANSPORTS}, got {value!r}'
    elif name in ('image_topic_format', 'camera_info_topic_format') and '{camera}' not in value:
        return f"{name} must contain '{{camera}}', got {value!r}"
    elif name == 'calibration.source' and value not in CALIBRATION_SOURCES:
        return f'calibration.source must be one of {CALIBRATION_SOURCES}, got {value!r}'
    elif name == 'frame_id' and not value:
        return 'frame_id must not be empty'
    elif name == 'model.device' and value not in DEVICES:
        return f'model.device must be one of {DEVICES}, got {value!r}'
    elif name == 'model.precision' and value not in ('auto', *PRECISIONS):
        return f"model.precision must be one of {('auto', *PRECISIONS)}, got {value!r}"
    elif name == 'model.threads' and value < 0:
        return f'model.threads must be >= 0, got {value!r}'
    elif name == 'model.preset' and not value:
        return 'model.preset must not be empty'
    elif name == 'model.bev_frame':
        return _bev_frame_reason(value)
    elif name in ('can_bus.odometry_topic', 'can_bus.imu_topic') and value.strip() != value:
        return f'{name} must not have surrounding spaces, got {value!r}'
    elif name == 'can_bus.max_age_s' and not (math.isfinite(value) and value > 0.0):
        return f'can_bus.max_age_s must be finite and > 0, got {value!r}'
    elif name == 'sync.slop_s' and not (math.isfinite(value) and value >= 0.0):
        return f'sync.slop_s must be finite and >= 0, got {value!r}'
    elif name == 'sync.max_lead_s' and not (math.isfinite(value) and value > 0.0):
        return f'sync.max_lead_s must be finite and > 0, got {value!r}'
    elif name == 'input.qos' and value not in INPUT_QOS:
        return f'input.qos must be one of {INPUT_QOS}, got {value!r}'
    elif name == 'input.max_image_pixels' and value < 1:
        return f'input.max_image_pixels must be >= 1, got {value!r}'
    elif name == 'output.score_threshold' and not 0.0 <= value <= 1.0:
        return f'output.score_threshold must be in [0, 1], got {value!r}'
    elif name == 'output.max_elements' and value < 1:
        return f'output.max_elements must be >= 1, got {value!r}'
    elif name == 'diagnostics.period_s' and not (math.isfinite(value) and value > 0.0):
        return f'diagnostics.period_s must be finite and > 0, got {value!r}'
    return None


def bev_frame_pose(value: str) -> np.ndarray | None:
    """``model.bev_frame`` as numbers -> (4, 4) ``frame_id <- bev``; None for '' or a frame name.

    A value whose first word is a number is a pose (:func:`~insmapper_ros.model.bev_frame.
    parse_pose`); any other non-empty value names a TF frame.

    Raises:
        ConfigError: for numbers that are not 4 or 6 finite values.
    """
    words = value.replace(',', ' ').split()
    if not words:
        return None
    try:
        float(words[0])
    except ValueError:
        return None
    from insmapper_ros.model.bev_frame import parse_pose  # lazily: the model package loads torch

    return parse_pose(value)


def _bev_frame_reason(value: str) -> str | None:
    """Why ``value`` is not a valid ``model.bev_frame``, or None."""
    try:
        pose = bev_frame_pose(value)
    except ConfigError as err:
        return f'model.bev_frame: {err}'
    if pose is None and value and (len(value.split()) != 1 or value != value.strip()):
        return (f"model.bev_frame {value!r} is neither a TF frame name (one word) nor numbers "
                "'x y z yaw_deg [pitch_deg roll_deg]'")
    return None


def validate(changes: Mapping[str, Any], running: bool) -> str | None:
    """The reason a set of parameter changes is refused, or None to accept it.

    Args:
        changes: parameter name -> new value.
        running: True once the node has started (only ``live`` parameters may change then).
    """
    for name, value in changes.items():
        if name in ('use_sim_time', 'start_type_description_service'):
            continue  # rclpy's own parameters
        reason = _check_value(name, value)
        if reason is not None:
            return reason
        if running and not SPECS[name].live:
            return f'{name} is read-only after start; restart the node to change it'
    return None


@dataclass(frozen=True)
class NodeParams:
    """The node's resolved parameters; field names mirror the parameter names with ``_``."""

    cameras: tuple[str, ...]
    image_transport: str
    image_topic_format: str
    camera_info_topic_format: str
    input_qos: str
    input_max_image_pixels: int
    input_reduced_decode: bool
    calibration_source: str
    calibration_file: str
    frame_id: str
    model_checkpoint: str
    model_preset: str
    model_device: str
    model_precision: str
    model_threads: int
    model_bev_frame: str
    sync_slop_s: float
    sync_max_lead_s: float
    can_bus_odometry_topic: str
    can_bus_imu_topic: str
    can_bus_max_age_s: float
    output_score_threshold: float
    output_max_elements: int
    output_markers: bool
    diagnostics_period_s: float

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> NodeParams:
        """Build from parameter values (missing ones take their defaults).

        Raises:
            ConfigError: naming the first invalid value or an unknown name.
        """
        merged = {spec.name: spec.default for spec in PARAMETERS}
        merged.update(values)
        reason = validate(merged, running=False)
        if reason is not None:
            raise ConfigError(reason)
        if merged['calibration.source'] == 'file' and not merged['calibration.file']:
            raise ConfigError("calibration.source is 'file' but calibration.file is empty")
        if not merged['sync.max_lead_s'] > merged['sync.slop_s']:
            raise ConfigError(f"sync.max_lead_s ({merged['sync.max_lead_s']!r}) must be greater "
                              f"than sync.slop_s ({merged['sync.slop_s']!r})")
        kwargs = {name.replace('.', '_'): typed_value(name, value)
                  for name, value in merged.items() if name in SPECS}
        kwargs['cameras'] = tuple(kwargs['cameras'])
        return cls(**kwargs)

    def image_topic(self, camera: str) -> str:
        """Image topic of ``camera`` for the configured transport."""
        topic = self.image_topic_format.format(camera=camera)
        return topic + names.COMPRESSED_SUFFIX if self.image_transport == 'compressed' else topic

    def camera_info_topic(self, camera: str) -> str:
        """CameraInfo topic of ``camera``."""
        return self.camera_info_topic_format.format(camera=camera)
