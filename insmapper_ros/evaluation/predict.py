"""Run a model over decoded bag frames and score it with the MapTR Chamfer AP protocol.

Shared by ``insmapper eval --checkpoint`` and the trainer's validation passes
(:func:`insmapper_ros.training.validate.validate`). The frames come from a
:class:`~insmapper_ros.bags.frame_cache.FrameCache` (the training dataset is one); each is
preprocessed exactly as :class:`~insmapper_ros.model.mapper.MapPredictor` does
(:func:`~insmapper_ros.model.preprocess.preprocess_frame`), without augmentation.

Models that predict in another BEV frame (MapTR's, ``config.bev_frame = nuscenes_lidar``) run in
its default pose (:meth:`~insmapper_ros.model.bev_frame.BevFrame.default`) and their predictions
are moved to ``base_link`` by the same :class:`~insmapper_ros.model.bev_frame.BevFrame` the node's
predictor uses; models with fewer classes than the ground truth (MapTR's three) are scored on
their classes only.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext

import numpy as np
import torch
from torch import nn

from insmapper_ros.bags.frame_cache import FrameCache
from insmapper_ros.evaluation.chamfer_ap import EvalResult, evaluate, frame_from_elements
from insmapper_ros.map_element import CLASS_NAMES, MapElement
from insmapper_ros.model.bev_frame import BevFrame
from insmapper_ros.model.postprocess import bev_range_of, postprocess
from insmapper_ros.model.preprocess import preprocess_frame


def _model_input(frames: FrameCache, index: int,
                 bev: BevFrame) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, 3, H, W) images and (N, 4, 4) projections (into ``bev``) of frame ``index``."""
    frame = frames.frame(index)
    return preprocess_frame([np.asarray(im) for im in frame.images], frame.intrinsics,
                            bev.cameras_to_bev(frame.base_from_optical), frames.config.input)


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
    bev = BevFrame.default(frames.config.bev_frame)
    out: list[list[MapElement]] = []
    try:
        for start in range(0, len(frames), batch_size):
            batch = [_model_input(frames, i, bev)
                     for i in range(start, min(start + batch_size, len(frames)))]
            images = torch.stack([b[0] for b in batch]).to(device)
            projections = torch.stack([b[1] for b in batch]).to(device)
            context = (torch.autocast(device.type, dtype=autocast_dtype)
                       if autocast_dtype is not None else nullcontext())
            with context:
                output = model(images, projections)
            out.extend(bev.elements_to_base(e) for e in postprocess(output, bev_range))
            if progress is not None:
                progress(len(batch))
    finally:
        model.train(was_training)
    return out


ScoringPair = tuple[list[MapElement], list[MapElement]]


def scoring_pairs(frames: FrameCache, predictions: list[list[MapElement]]
                  ) -> tuple[list[ScoringPair], tuple[str, ...]]:
    """Per-frame (ground truth, predictions) pairs and the class names they are scored on.

    A model of K < 4 classes (MapTR's 3) is scored on the first K, its own: the ground truth of
    the other classes is left out of each pair.

    Args:
        frames: the decoded frames; ``frames.config`` is the model's config.
        predictions: one list of predicted elements per frame, in frame order.

    Returns:
        The pairs in frame order, and the first K names of
        :data:`~insmapper_ros.map_element.CLASS_NAMES`.
    """
    num_classes = frames.config.num_classes
    pairs = [([e for e in frames.frame(i).ground_truth if e.category < num_classes], pred)
             for i, pred in enumerate(predictions)]
    return pairs, CLASS_NAMES[:num_classes]


def score_predictions(frames: FrameCache,
                      predictions: list[list[MapElement]]) -> EvalResult:
    """Chamfer AP of per-frame predictions against the frames' ground truth.

    The ground truth and the classes are those of :func:`scoring_pairs`.
    """
    pairs, class_names = scoring_pairs(frames, predictions)
    return evaluate([frame_from_elements(gt, pred) for gt, pred in pairs], class_names)
