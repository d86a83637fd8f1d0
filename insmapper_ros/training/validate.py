"""Run a model over a :class:`BagDataset` and score it with the MapTR Chamfer AP protocol.

Shared by the trainer (validation passes) and ``insmapper eval --checkpoint``.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext

import torch
from torch import nn

from insmapper_ros.evaluation.chamfer_ap import EvalResult, evaluate, frame_from_elements
from insmapper_ros.map_element import MapElement
from insmapper_ros.model.postprocess import bev_range_of, postprocess
from insmapper_ros.training.dataset import BagDataset


@torch.no_grad()
def predict_dataset(model: nn.Module, dataset: BagDataset, device: torch.device,
                    batch_size: int = 2, autocast_dtype: torch.dtype | None = None,
                    progress: Callable[[int], None] | None = None) -> list[list[MapElement]]:
    """Predicted elements (top-50, no score threshold, ``base_link`` metres) per frame.

    The model is put in eval mode for the pass and its previous mode is restored.
    """
    was_training = model.training
    model.eval()
    bev_range = bev_range_of(dataset.config.bev_range_m)
    out: list[list[MapElement]] = []
    try:
        for start in range(0, len(dataset), batch_size):
            samples = [dataset.sample(i) for i in range(start, min(start + batch_size,
                                                                      len(dataset)))]
            images = torch.stack([s.images for s in samples]).to(device)
            projections = torch.stack([s.projections for s in samples]).to(device)
            context = (torch.autocast(device.type, dtype=autocast_dtype)
                       if autocast_dtype is not None else nullcontext())
            with context:
                output = model(images, projections)
            out.extend(postprocess(output, bev_range))
            if progress is not None:
                progress(len(samples))
    finally:
        model.train(was_training)
    return out


def score_predictions(dataset: BagDataset,
                      predictions: list[list[MapElement]]) -> EvalResult:
    """Chamfer AP of per-frame predictions against the dataset's ground truth."""
    frames = [frame_from_elements(dataset.frame(i).ground_truth, pred)
              for i, pred in enumerate(predictions)]
    return evaluate(frames)


def validate(model: nn.Module, dataset: BagDataset, device: torch.device,
             batch_size: int = 2, autocast_dtype: torch.dtype | None = None) -> EvalResult:
    """:func:`predict_dataset` then :func:`score_predictions`."""
    return score_predictions(dataset, predict_dataset(model, dataset, device, batch_size,
                                                      autocast_dtype))
