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
from insmapper_ros.evaluation.topo import (
    TopoParams,
    TopoResult,
    TopoScore,
    evaluate_topo,
    topo_score,
)

__all__ = [
    'EvalFrame',
    'EvalResult',
    'TopoParams',
    'TopoResult',
    'TopoScore',
    'average_precision',
    'chamfer_distance',
    'evaluate',
    'evaluate_topo',
    'frame_from_elements',
    'resample_polylines',
    'topo_score',
]
