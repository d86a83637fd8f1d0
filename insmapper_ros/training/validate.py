"""The trainer's validation pass: predict over the validation bags, then Chamfer AP.

The prediction and scoring live in :mod:`insmapper_ros.evaluation.predict`, shared with
``insmapper eval --checkpoint``.
"""

from __future__ import annotations

import torch
from torch import nn

from insmapper_ros.evaluation.chamfer_ap import EvalResult
from insmapper_ros.evaluation.predict import predict_dataset, score_predictions
from insmapper_ros.training.dataset import BagDataset


def validate(model: nn.Module, dataset: BagDataset, device: torch.device,
             batch_size: int = 2, autocast_dtype: torch.dtype | None = None) -> EvalResult:
    """:func:`predict_dataset` then :func:`score_predictions` over ``dataset``."""
    return score_predictions(dataset, predict_dataset(model, dataset, device, batch_size,
                                                      autocast_dtype))
