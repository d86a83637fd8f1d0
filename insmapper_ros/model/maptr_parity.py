"""The low-level entry for holding our MapTR presets against MapTR's own code.

:func:`run_maptr` takes exactly what MapTR's ``forward_test`` reads (the normalised, padded image
tensor, ``lidar2img``, ``img_shape`` and the can_bus vector of ``img_metas``) and returns what
MapTR's ``MapTRHead.forward`` and ``get_bboxes`` return, in MapTR's layout: logits, normalised
points and ``minmax`` boxes of every decoder layer, the BEV embedding, the neck features and the
NMS-free post-processed predictions. ``tests/model/test_maptr_parity.py`` matches it against the
outputs of MapTR's code in ``shared/fixtures/maptr_nano``.

Shape letters: L decoder layers, B batch, N cameras, Q instances (``num_vec``), P points per
instance, K classes, Y/X BEV rows/columns (``bev_h`` / ``bev_w``), d channels.

MapTR's frame: nuScenes LIDAR_TOP (x right, y forward), ``pc_range`` [-15, -30, -2, 15, 30, 2];
normalised x maps to ``x_n * 30 - 15`` and y to ``y_n * 60 - 30`` metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from insmapper_ros.errors import InputError
from insmapper_ros.model.insmapper import InsMapper
from insmapper_ros.model.maptr_encoder import single_frame_can_bus

MAPTR_MAX_NUM = 50
# MapTRNMSFreeCoder.post_center_range of both configs: [x_min, y_min, x_max, y_max] x 2
MAPTR_POST_CENTER_RANGE = (-20.0, -35.0, -20.0, -35.0, 20.0, 35.0, 20.0, 35.0)


@dataclass
class MapTRPredictions:
    """MapTR's ``get_bboxes`` output for one sample (``max_num`` selections, best first).

    Attributes:
        boxes_3d: (k, 4) float32 [x_min, y_min, x_max, y_max] metres, BEV (lidar) frame.
        scores_3d: (k,) float32 sigmoid scores.
        labels_3d: (k,) int64 class ids (0 divider, 1 ped_crossing, 2 boundary).
        pts_3d: (k, P, 2) float32 metres, BEV (lidar) frame.
        instance: (k,) int64 the query (``vec``) each selection comes from (not in MapTR's
            output; handy for matching).
    """

    boxes_3d: torch.Tensor
    scores_3d: torch.Tensor
    labels_3d: torch.Tensor
    pts_3d: torch.Tensor
    instance: torch.Tensor


@dataclass
class MapTRRawOutputs:
    """Everything :func:`run_maptr` returns, float32 CPU tensors in MapTR's layout.

    Attributes:
        all_cls_scores: (L, B, Q, K) logits of every decoder layer.
        all_pts_preds: (L, B, Q, P, 2) normalised points of every layer.
        all_bbox_preds: (L, B, Q, 4) normalised (cx, cy, w, h) of each line's min/max box.
        bev_embed: (B, Y*X, d) encoder output, row ``i * X + j`` = BEV cell (row i, column j).
        img_feats: (B, N, d, h, w) the one FPN level fed to the encoder.
        predictions: one :class:`MapTRPredictions` per sample.
    """

    all_cls_scores: torch.Tensor
    all_pts_preds: torch.Tensor
    all_bbox_preds: torch.Tensor
    bev_embed: torch.Tensor
    img_feats: torch.Tensor
    predictions: list[MapTRPredictions]


def minmax_boxes(points_norm: torch.Tensor) -> torch.Tensor:
    """MapTR's ``transform_box`` (``minmax``): (..., P, 2) points -> (..., 4) (cx, cy, w, h)."""
    x, y = points_norm[..., 0], points_norm[..., 1]
    x1, y1 = x.min(-1, keepdim=True)[0], y.min(-1, keepdim=True)[0]
    x2, y2 = x.max(-1, keepdim=True)[0], y.max(-1, keepdim=True)[0]
    # mmdet's bbox_xyxy_to_cxcywh, same operation order
    return torch.cat([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1], -1)


def maptr_decode(cls_scores: torch.Tensor, pts_norm: torch.Tensor, bbox_norm: torch.Tensor,
                 bev_range_m: tuple[float, float, float, float],
                 max_num: int = MAPTR_MAX_NUM) -> MapTRPredictions:
    """MapTR's ``MapTRNMSFreeCoder.decode_single`` for one sample (no score threshold).

    Args:
        cls_scores: (Q, K) last-layer logits.
        pts_norm: (Q, P, 2) last-layer normalised points.
        bbox_norm: (Q, 4) normalised (cx, cy, w, h).
        bev_range_m: (x_min, x_max, y_min, y_max) = pc_range x and y.
        max_num: selections (MapTR 50).
    """
    num_classes = cls_scores.shape[-1]
    scores, index = cls_scores.sigmoid().view(-1).topk(max_num)
    labels = index % num_classes
    instance = torch.div(index, num_classes, rounding_mode='floor')
    x0, x1, y0, y1 = bev_range_m
    # denormalize_2d_bbox: cxcywh -> xyxy (mmdet order), then scale and shift in float32
    cx, cy, w, h = bbox_norm[instance].unbind(-1)
    boxes = torch.stack([cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h], -1)
    boxes[:, 0::2] = boxes[:, 0::2] * (x1 - x0) + x0
    boxes[:, 1::2] = boxes[:, 1::2] * (y1 - y0) + y0
    pts = pts_norm[instance].clone()
    pts[..., 0:1] = pts_norm[instance][..., 0:1] * (x1 - x0) + x0
    pts[..., 1:2] = pts_norm[instance][..., 1:2] * (y1 - y0) + y0
    limits = torch.tensor(MAPTR_POST_CENTER_RANGE, dtype=boxes.dtype)
    keep = (boxes >= limits[:4]).all(1) & (boxes <= limits[4:]).all(1)
    return MapTRPredictions(boxes_3d=boxes[keep], scores_3d=scores[keep],
                            labels_3d=labels[keep], pts_3d=pts[keep], instance=instance[keep])


@torch.inference_mode()
def run_maptr(model: InsMapper, img: torch.Tensor, lidar2img: np.ndarray | torch.Tensor,
              img_shape: tuple[int, int], can_bus: np.ndarray,
              max_num: int = MAPTR_MAX_NUM) -> MapTRRawOutputs:
    """Run a ``maptr_*`` model on MapTR's own inputs (single frame, eval mode, fp32, CPU).

    Args:
        model: a model built from a ``maptr_nano`` / ``maptr_tiny`` config (e.g. imported with
            :func:`insmapper_ros.model.import_maptr.import_maptr`).
        img: (B, N, 3, Hp, Wp) float32, MapTR's ``img``: normalised RGB, zero-padded bottom/right.
        lidar2img: (B, N, 4, 4) MapTR's ``img_metas[b]['lidar2img']`` (LIDAR_TOP -> pixels of the
            scaled image); converted to float32 as MapTR does.
        img_shape: (Hp, Wp), ``img_metas[0]['img_shape'][0][:2]``: MapTR divides u, v by it.
        can_bus: (B, 18) ``img_metas[b]['can_bus']`` as the dataset fills it; MapTR's
            single-frame zeroing (:func:`single_frame_can_bus`) is applied here.
        max_num: selections of the post-processing (MapTR 50).

    Returns:
        :class:`MapTRRawOutputs`.

    Raises:
        InputError: for inputs of the wrong shape.
    """
    if img.dim() != 5 or img.shape[2] != 3:
        raise InputError(f'img must be (B, N, 3, Hp, Wp), got {tuple(img.shape)}')
    batch, cams = img.shape[:2]
    lidar2img = torch.as_tensor(np.asarray(lidar2img), dtype=torch.float32)
    if lidar2img.shape != (batch, cams, 4, 4):
        raise InputError(f'lidar2img must be {(batch, cams, 4, 4)}, got {tuple(lidar2img.shape)}')
    can_bus = np.asarray(can_bus, dtype=np.float64).reshape(batch, -1)
    seen = torch.tensor(np.stack([single_frame_can_bus(c) for c in can_bus]),
                        dtype=torch.float32)
    model = model.eval()
    cfg = model.config
    feats = model.image_features(img.float())
    bev = model.view_transform(feats, lidar2img, (int(img_shape[0]), int(img_shape[1])), seen)
    bev_tokens = bev.flatten(2).transpose(1, 2)  # (B, d, Y, X) -> (B, Y*X, d)
    layers = model._decode(model.queries(), cfg.queries.num_instances, bev_tokens,
                           tuple(bev.shape[2:]))
    cls = torch.stack([layer.pred_logits for layer in layers])
    pts = torch.stack([layer.pred_points for layer in layers])
    boxes = minmax_boxes(pts)
    predictions = [maptr_decode(cls[-1, b], pts[-1, b], boxes[-1, b], cfg.bev_range_m, max_num)
                   for b in range(batch)]
    return MapTRRawOutputs(all_cls_scores=cls, all_pts_preds=pts, all_bbox_preds=boxes,
                           bev_embed=bev_tokens, img_feats=feats, predictions=predictions)
