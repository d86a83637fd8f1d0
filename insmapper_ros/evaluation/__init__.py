"""Evaluation: MapTR Chamfer AP, TOPO, and reports. ROS-free."""

from insmapper_ros.evaluation.chamfer_ap import (
    EvalFrame,
    EvalResult,
    average_precision,
    chamfer_distance,
    evaluate,
    frame_from_elements,
)
from insmapper_ros.evaluation.resample import resample_polylines

__all__ = [
    'EvalFrame',
    'EvalResult',
    'average_precision',
    'chamfer_distance',
    'evaluate',
    'frame_from_elements',
    'resample_polylines',
]
