"""Perspective-view (PV) line segmentation: targets and loss of a MapTRv2 aid (off by default).

MapTRv2 (``aux_seg.pv_seg``) supervises each camera's image features with the GT polylines
projected into that camera: one foreground channel (``seg_classes=1``), lines drawn
``pv_thickness=1`` cell wide on the feature map (``feat_down_sample``), and ``SimpleLoss`` =
binary cross-entropy with ``pos_weight=1.0``, weight 2.0 (``maptrv2_nusc_r50_24ep``). Enabled here
by ``aux.pv_seg_weight`` > 0 in the model config (MapTRv2: 2.0); the head
(:class:`~insmapper_ros.model.heads.PvSegmentationHead`) runs on the neck output in training
mode only, so inference never pays for it. Not part of the InsMapper paper setting.

Target of camera n: every GT element of the classes in :data:`PV_CLASSES` (divider,
ped_crossing, boundary; the painted ones), its points taken on the ground (z = 0 of base_link, as
the procedural worlds put base_link on flat ground; MapTRv2 takes z = -1.6 m in LIDAR_TOP, its
ground), projected with the sample's ``projections[n]`` (base_link -> input pixels, exactly what
the model's view transform uses), drawn one feature cell wide at the neck's resolution: cell
(r, c) covers input pixels ``[r * s, (r + 1) * s) x [c * s, (c + 1) * s)``, s the backbone's
output stride (16 for ``small_lite``: a 176 x 320 input gives 11 x 20 cells).

Deviations from MapTRv2:

- Segments are clipped at the near plane (depth :data:`NEAR_M`) in 3D before they are
  projected, so a line that passes beside or behind the camera draws only its visible part.
  MapTRv2 samples 200 points per line and drops those with depth <= 0, which joins the last
  point before the camera to the first one after it with a false stroke.
- Centerlines are not drawn (MapTRv2 draws every GT instance of its three classes): they are
  virtual lines with nothing painted on the road where they run.
- Occlusion is ignored, as in MapTRv2: a line behind a parked car or a building is drawn as if
  visible.
- The GT is used as stored (the bags crop it to the BEV range); no other range cut.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (the usual alias)

from insmapper_ros.errors import InputError
from insmapper_ros.map_element import Category, MapElement

PV_SEG_POS_WEIGHT = 1.0  # MapTRv2 loss_pv_seg: SimpleLoss(pos_weight=1.0, loss_weight=2.0)
PV_CLASSES = (Category.DIVIDER, Category.PED_CROSSING, Category.BOUNDARY)
NEAR_M = 0.1  # near-plane depth of the clipping, metres along the optical axis
_SHIFT = 4  # cv2 fixed-point bits for sub-cell accuracy


def feature_size(height: int, width: int, stride: int) -> tuple[int, int]:
    """(h, w) of the feature map of an ``height x width`` input at ``stride`` ('same' padding)."""
    return -(-height // stride), -(-width // stride)


def _clipped_segments(points_h: np.ndarray, projection: np.ndarray, near_m: float
                      ) -> np.ndarray:
    """(S, 2, 2) input-pixel (u, v) end points of a polyline's segments in front of a camera.

    Args:
        points_h: (P, 4) homogeneous base_link points of one polyline.
        projection: (4, 4) base_link -> ``(u*z, v*z, z, 1)`` input pixels.
        near_m: segments are cut where their depth z falls below this.
    """
    image_h = points_h @ projection.T  # (P, 4): u*z, v*z, z, 1
    start, end = image_h[:-1], image_h[1:]  # (S, 4)
    z0, z1 = start[:, 2], end[:, 2]
    keep = (z0 >= near_m) | (z1 >= near_m)
    start, end, z0, z1 = start[keep], end[keep], z0[keep], z1[keep]
    # The projection is linear in the homogeneous point, so cutting the 3D segment at depth
    # near_m is the same interpolation of its projected homogeneous end points.
    with np.errstate(divide='ignore', invalid='ignore'):
        t = np.where(z1 != z0, (near_m - z0) / (z1 - z0), 0.0)[:, None]
    cut = start + t * (end - start)  # (S, 4) the point at depth near_m
    start = np.where((z0 < near_m)[:, None], cut, start)
    end = np.where((z1 < near_m)[:, None], cut, end)
    ends = np.stack([start, end], axis=1)  # (S, 2, 4)
    return ends[..., :2] / ends[..., 2:3]


def rasterise_pv(elements: Sequence[MapElement], projections: np.ndarray,
                 input_hw: tuple[int, int], stride: int, near_m: float = NEAR_M) -> np.ndarray:
    """(N, 1, h, w) float32 0/1 per-camera masks of the GT lines, one feature cell wide.

    Args:
        elements: GT elements in base_link metres; those outside :data:`PV_CLASSES` are skipped.
        projections: (N, 4, 4) base_link -> input pixels, as ``preprocess_frame`` returns them.
        input_hw: (H, W) of the padded network input.
        stride: the backbone's output stride; the masks are ``feature_size(H, W, stride)``.
        near_m: near-plane depth of the clipping (module docstring).

    Returns:
        The masks, cell (r, c) covering input pixels ``[r * s, (r + 1) * s)`` by
        ``[c * s, (c + 1) * s)``.
    """
    height, width = feature_size(*input_hw, stride)
    projections = np.asarray(projections, dtype=np.float64)
    masks = np.zeros((len(projections), 1, height, width), dtype=np.uint8)
    lines = [np.asarray(e.points_m, dtype=np.float64) for e in elements
             if int(e.category) in PV_CLASSES]
    if not lines:
        return masks.astype(np.float32)
    for cam, projection in enumerate(projections):
        layer = np.ascontiguousarray(masks[cam, 0])
        for points in lines:
            # (P, 2) ground points -> (P, 4) homogeneous at z = 0
            points_h = np.concatenate([points, np.zeros((len(points), 1)),
                                       np.ones((len(points), 1))], axis=1)
            segments = _clipped_segments(points_h, projection, near_m)
            if not len(segments):
                continue
            # cv2 draws in pixel-centre coordinates: cell c covers [c, c + 1) of u / s.
            cells = segments / stride - 0.5
            fixed = np.round(np.clip(cells, -1e5, 1e5) * (1 << _SHIFT)).astype(np.int32)
            cv2.polylines(layer, list(fixed), isClosed=False, color=1, thickness=1,
                          shift=_SHIFT)
        masks[cam, 0] = layer
    return masks.astype(np.float32)


def pv_seg_loss(logits: torch.Tensor, masks: torch.Tensor, weight: float) -> torch.Tensor:
    """``weight`` x BCE (pos_weight 1) of (B, N, 1, h, w) logits against 0/1 masks, mean.

    Raises:
        InputError: when the masks' shape is not the logits' (a target rasterised for another
            input size or stride).
    """
    if masks.shape != logits.shape:
        raise InputError(f'PV segmentation masks {tuple(masks.shape)} do not match the '
                         f'logits {tuple(logits.shape)}')
    pos_weight = logits.new_tensor(PV_SEG_POS_WEIGHT, dtype=torch.float32)
    return weight * F.binary_cross_entropy_with_logits(
        logits.float(), masks.to(logits.device, torch.float32), pos_weight=pos_weight)
