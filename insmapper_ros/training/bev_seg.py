"""Auxiliary BEV segmentation targets and loss (MapTRv2 convergence aid; off by default).

MapTRv2 (``aux_seg.bev_seg``) adds a BEV segmentation head supervised with the rasterised GT
polylines: ``seg_classes=1`` (every map element in one channel), lines drawn one cell wide, and
``SimpleLoss`` = binary cross-entropy with ``pos_weight=4.0``, weight 1.0. Enabled here by
``aux.bev_seg_classes`` in the model config: 1 merges all classes as MapTRv2 does, K gives one
channel per class. Not part of the InsMapper paper setting; never on for ``paper_r50``.

Grid: cell (i, j) of the (X, Y) target covers base_link x in ``x_min + [i, i + 1) * cell_x``
and y in ``y_min + [j, j + 1) * cell_y`` (the GKT BEV queries' cell centres, docs/spec/model.md 1).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (the usual alias)

from insmapper_ros.geometry import BevRange
from insmapper_ros.map_element import MapElement

SEG_POS_WEIGHT = 4.0
SEG_LOSS_WEIGHT = 1.0
_SHIFT = 4  # cv2 fixed-point bits for sub-cell accuracy


def rasterise_elements(elements: Sequence[MapElement], num_classes: int, bev_x: int, bev_y: int,
                       bev_range: BevRange) -> np.ndarray:
    """(K_seg, X, Y) float32 0/1 mask of the elements' polylines, one cell wide.

    With ``num_classes == 1`` every element goes to channel 0, else to its category.
    """
    mask = np.zeros((num_classes, bev_x, bev_y), dtype=np.uint8)
    cell_x = (bev_range.x_max - bev_range.x_min) / bev_x
    cell_y = (bev_range.y_max - bev_range.y_min) / bev_y
    for element in elements:
        points = np.asarray(element.points_m, dtype=np.float64)
        # cv2 draws (col, row) = (j, i) in pixel-centre coordinates: cell j covers [j, j + 1).
        cols = (points[:, 1] - bev_range.y_min) / cell_y - 0.5
        rows = (points[:, 0] - bev_range.x_min) / cell_x - 0.5
        pts = np.round(np.stack([cols, rows], axis=1) * (1 << _SHIFT)).astype(np.int32)
        channel = 0 if num_classes == 1 else int(element.category)
        layer = np.ascontiguousarray(mask[channel])
        cv2.polylines(layer, [pts], isClosed=False, color=1, thickness=1, shift=_SHIFT)
        mask[channel] = layer
    return mask.astype(np.float32)


def bev_seg_loss(logits: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
    """Weighted BCE (pos_weight 4) of (B, K_seg, X, Y) logits against 0/1 masks, mean."""
    pos_weight = logits.new_tensor(SEG_POS_WEIGHT)
    return SEG_LOSS_WEIGHT * F.binary_cross_entropy_with_logits(
        logits.float(), masks.to(logits.device, torch.float32), pos_weight=pos_weight)
