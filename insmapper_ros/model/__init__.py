"""The InsMapper network: config, builder, pre/post-processing, checkpoints and ``MapPredictor``.

ROS-free: nothing here imports ``rclpy``.
"""

from insmapper_ros.model.checkpoint import load_model, read_checkpoint, save_checkpoint
from insmapper_ros.model.config import (
    ModelConfig,
    config_from_dict,
    config_to_dict,
    load_config,
    preset,
    save_config,
)
from insmapper_ros.model.insmapper import InsMapper, build_model
from insmapper_ros.model.mapper import MapPredictor, Timing
from insmapper_ros.model.outputs import LayerOutput, ModelOutput
from insmapper_ros.model.postprocess import postprocess
from insmapper_ros.model.preprocess import preprocess_frame

__all__ = [
    'InsMapper', 'LayerOutput', 'MapPredictor', 'ModelConfig', 'ModelOutput', 'Timing',
    'build_model',
    'config_from_dict', 'config_to_dict', 'load_config', 'load_model', 'postprocess',
    'preprocess_frame', 'preset', 'read_checkpoint', 'save_checkpoint', 'save_config',
]
