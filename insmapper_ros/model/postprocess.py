"""Model output -> metre-space map elements in base_link (docs/spec/model.md section 2).

Last layer only; sigmoid scores; the (Q x K) score matrix is flattened and its top-k taken
(label = index mod K, instance = index div K), so an instance can appear with two labels as in
MapTR; no NMS. Points are de-normalised to metres over the BEV range.

Closing **[our choice]**: a ``ped_crossing`` prediction is a polygon (``closed=True``) when its
first and last points are within ``close_tolerance_m`` (default 1.0 m, about 3 BEV cells of the
paper grid); its last point is then set equal to its first, as the ground truth's rings are.
Other classes are returned open, and crossings whose ends are farther apart stay open.
"""

from __future__ import annotations

import numpy as np

from insmapper_ros.errors import InputError
from insmapper_ros.geometry import BevRange, points_norm_to_m
from insmapper_ros.map_element import Category, MapElement
from insmapper_ros.model.outputs import LayerOutput

DEFAULT_MAX_ELEMENTS = 50
DEFAULT_CLOSE_TOLERANCE_M = 1.0


def postprocess(output: LayerOutput, bev_range: BevRange,
                score_threshold: float | None = None,
                max_elements: int | None = None,
                close_tolerance_m: float = DEFAULT_CLOSE_TOLERANCE_M,
                frame_id: str = 'base_link') -> list[list[MapElement]]:
    """Decode a batch of predictions.

    Args:
        output: last-layer ``pred_logits`` (B, Q, K) and ``pred_points`` (B, Q, P, 2)
            normalised.
        bev_range: the range the points are normalised over.
        score_threshold: keep elements with score >= this; None keeps all top-k.
        max_elements: k of the top-k (default 50, at most Q * K).
        close_tolerance_m: end-point distance under which a ped_crossing is closed.
        frame_id: frame of the returned points.

    Returns:
        per batch item, map elements sorted by descending score, points (P, 2) float64 metres.

    Raises:
        InputError: for a threshold outside [0, 1] or a non-positive ``max_elements``.
    """
    if score_threshold is not None and not 0.0 <= score_threshold <= 1.0:
        raise InputError(f'score_threshold = {score_threshold!r} must be in [0, 1]')
    k_max = DEFAULT_MAX_ELEMENTS if max_elements is None else max_elements
    if isinstance(k_max, bool) or not isinstance(k_max, int) or k_max <= 0:
        raise InputError(f'max_elements = {max_elements!r} must be a positive int')
    logits = output.pred_logits.detach().float().cpu()
    points_norm = output.pred_points.detach().float().cpu().numpy().astype(np.float64)
    batch, _, num_classes = logits.shape
    # (B, Q, K) -> (B, Q*K)
    scores = logits.sigmoid().flatten(1)
    top_scores, top_index = scores.topk(min(k_max, scores.shape[1]), dim=1)
    results = []
    for b in range(batch):
        elements = []
        for score, index in zip(top_scores[b].tolist(), top_index[b].tolist(), strict=True):
            if score_threshold is not None and score < score_threshold:
                break
            label, instance = index % num_classes, index // num_classes
            points_m = points_norm_to_m(points_norm[b, instance], bev_range)
            closed = False
            if label == Category.PED_CROSSING:
                closed = bool(np.linalg.norm(points_m[0] - points_m[-1]) <= close_tolerance_m)
                if closed:
                    points_m[-1] = points_m[0]
            elements.append(MapElement(category=label, points_m=points_m, score=float(score),
                                       closed=closed, frame_id=frame_id))
        results.append(elements)
    return results


def bev_range_of(bev_range_m: tuple[float, float, float, float]) -> BevRange:
    """The :class:`BevRange` of a config's ``bev_range_m``."""
    return BevRange(*bev_range_m)


