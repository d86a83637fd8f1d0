"""Run a model over decoded bag frames and score it with the MapTR Chamfer AP protocol.

Shared by ``insmapper eval --checkpoint`` and the trainer's validation passes
(:func:`insmapper_ros.training.validate.validate`). The frames come from a
:class:`~insmapper_ros.bags.frame_cache.FrameCache` (the training dataset is one); each is
preprocessed exactly as :class:`~insmapper_ros.model.mapper.MapPredictor` does
(:func:`~insmapper_ros.model.preprocess.preprocess_frame`), without augmentation.

Models that predict in another BEV frame (MapTR's, ``config.bev_frame = nuscenes_lidar``) run in
its default pose (:func:`~insmapper_ros.model.bev_frame.default_base_from_bev`) and their
predictions are moved to ``base_link``, as the node does; models with fewer classes than the
ground truth (MapTR's three) are scored on their classes only.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext

import numpy as np
import torch
from torch import nn

from insmapper_ros.bags.frame_cache import FrameCache
from insmapper_ros.evaluation.chamfer_ap import EvalResult, evaluate, frame_from_elements
from insmapper_ros.geometry import invert_transform
from insmapper_ros.map_element import CLASS_NAMES, MapElement
from insmapper_ros.model.bev_frame import default_base_from_bev, elements_to_base
from insmapper_ros.model.postprocess import bev_range_of, postprocess
from insmapper_ros.model.preprocess import preprocess_frame


def _model_input(frames: FrameCache, index: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, 3, H, W) images and (N, 4, 4) projections of frame ``index``."""
    frame = frames.frame(index)
    base_from_optical = frame.base_from_optical
    if frames.config.bev_frame != 'base_link':  # bev <- optical = bev <- base @ base <- optical
        bev_from_base = invert_transform(default_base_from_bev(frames.config.bev_frame))
        base_from_optical = [bev_from_base @ np.asarray(t, np.float64) for t in base_from_optical]
    return preprocess_frame([np.asarray(im) for im in frame.images], frame.intrinsics,
                            base_from_optical, frames.config.input)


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
            elements = postprocess(output, bev_range)
            if frames.config.bev_frame != 'base_link':
                base_from_bev = default_base_from_bev(frames.config.bev_frame)
                elements = [elements_to_base(e, base_from_bev) for e in elements]
            out.extend(elements)
            if progress is not None:
                progress(len(batch))
    finally:
        model.train(was_training)
    return out


def score_predictions(frames: FrameCache,
                      predictions: list[list[MapElement]]) -> EvalResult:
    """Chamfer AP of per-frame predictions against the frames' ground truth.

    A model of K < 4 classes is scored on the first K (its own); the GT of the others is left out.
    """
    num_classes = frames.config.num_classes
    scored = [frame_from_elements([e for e in frames.frame(i).ground_truth
                                   if e.category < num_classes], pred)
              for i, pred in enumerate(predictions)]
    return evaluate(scored, CLASS_NAMES[:num_classes])
