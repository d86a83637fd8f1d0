"""Run a model over decoded bag frames and score it with the MapTR Chamfer AP protocol.

Shared by ``insmapper eval --checkpoint`` and the trainer's validation passes
(:func:`insmapper_ros.training.validate.validate`). The frames come from a
:class:`~insmapper_ros.bags.frame_cache.FrameCache` (the training dataset is one); each is
preprocessed exactly as :class:`~insmapper_ros.model.mapper.Mapper` does
(:func:`~insmapper_ros.model.preprocess.preprocess_frame`), without augmentation.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext

import numpy as np
import torch
from torch import nn

from insmapper_ros.bags.frame_cache import FrameCache
from insmapper_ros.evaluation.chamfer_ap import EvalResult, evaluate, frame_from_elements
from insmapper_ros.map_element import MapElement
from insmapper_ros.model.postprocess import bev_range_of, postprocess
from insmapper_ros.model.preprocess import preprocess_frame


def _model_input(frames: FrameCache, index: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, 3, H, W) images and (N, 4, 4) projections of frame ``index``."""
    frame = frames.frame(index)
    return preprocess_frame([np.asarray(im) for im in frame.images], frame.intrinsics,
                            frame.base_from_optical, frames.config.input)


@torch.no_grad()
def predict_dataset(model: nn.Module, frames: FrameCache, device: torch.device,
                    batch_size: int = 2, autocast_dtype: torch.dtype | None = None,
                    progress: Callable[[int], None] | None = None) -> list[list[MapElement]]:
    """Predicted elements (top-50, no score threshold, ``base_link`` metres) per frame.

    The model is put in eval mode for the pass and its previous mode is restored.

    Args:
        model: an InsMapper network for ``frames.config``.
        frames: the decoded frames.
        device: where the forward passes run.
        batch_size: frames per forward pass.
        autocast_dtype: run the forward passes under ``torch.autocast`` with this dtype.
        progress: called with the number of frames after each batch.

    Returns:
        One list of predicted elements per frame, in frame order.
    """
    was_training = model.training
    model.eval()
    bev_range = bev_range_of(frames.config.bev_range_m)
    out: list[list[MapElement]] = []
    try:
        for start in range(0, len(frames), batch_size):
            batch = [_model_input(frames, i)
                     for i in range(start, min(start + batch_size, len(frames)))]
            images = torch.stack([b[0] for b in batch]).to(device)
            projections = torch.stack([b[1] for b in batch]).to(device)
            context = (torch.autocast(device.type, dtype=autocast_dtype)
                       if autocast_dtype is not None else nullcontext())
            with context:
                output = model(images, projections)
            out.extend(postprocess(output, bev_range))
            if progress is not None:
                progress(len(batch))
    finally:
        model.train(was_training)
    return out


def score_predictions(frames: FrameCache,
                      predictions: list[list[MapElement]]) -> EvalResult:
    """Chamfer AP of per-frame predictions against the frames' ground truth."""
    scored = [frame_from_elements(frames.frame(i).ground_truth, pred)
              for i, pred in enumerate(predictions)]
    return evaluate(scored)
