"""Chamfer-distance average precision, MapTR's evaluation protocol (docs/spec/model.md section 6).

Steps, as in MapTR's ``map_utils`` (``mean_ap.py``, ``tpfp.py``, ``tpfp_chamfer.py``):

1. every GT instance and every prediction is resampled to 100 points along its arc length;
   predictions with fewer than 2 points are dropped;
2. both are buffered by 2.0 m (flat caps, mitre joins, as MapTR) and a pair whose buffers do not
   intersect can never match (its Chamfer distance counts as infinite);
3. CD = 0.5 * (mean_i min_j D_ij + mean_j min_i D_ij) on the 100 x 100 distance matrix;
4. per frame and class, predictions by descending score each look at their single best GT;
   TP if CD <= tau and that GT is unclaimed, otherwise FP;
5. per class, all frames pooled, VOC "area" AP;
6. AP per class = mean over tau in (0.5, 1.0, 1.5) m, mAP = mean over classes.

How this differs from MapTR's code (not in its results):

- Distances are computed once for all thresholds and batched over all pairs (MapTR recomputes
  the buffers and the matrix per threshold, one ``cdist`` per pair).
- Exact pruning: CD is at least the distance between the two bounding boxes, and a prediction
  whose best CD exceeds the largest tau is an FP at every tau, so pairs whose boxes are farther
  apart than the largest tau are skipped, and buffers are built only for pairs with CD <= the
  largest tau. The TP/FP decisions are the same as without pruning.
- Ties in score are broken by input order (stable sorts); MapTR's ``np.argsort`` quicksort
  leaves large tied groups in an unspecified order.
- MapTR keeps a prediction that already has exactly 100 points as it is; here every prediction
  is resampled, as the spec says (identical for evenly spaced input).
- A class without GT gets AP 0, as MapTR's formula gives; it still counts in the mAP, as in
  MapTR's final ``cls_aps.mean(0).mean()``.

Units: metres in ``base_link`` (any common frame works; the metric is rigid-motion invariant).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from insmapper_ros.errors import InputError
from insmapper_ros.evaluation.buffer_filter import buffers_intersect
from insmapper_ros.evaluation.resample import resample_polylines
from insmapper_ros.map_element import CLASS_NAMES, MapElement

NUM_SAMPLE_POINTS = 100  # MapTR: num_fixed_sample_pts
_PAIR_CHUNK = 256  # pairs per distance batch: 256 x 100 x 100 float64 = 20 MB
_FRAME_CHUNK = 500  # frames resampled and matched together (bounds memory on 6k-frame sets)


class EvalFrame(NamedTuple):
    """Ground truth and predictions of one frame.

    Attributes:
        gt: ``(class_id, points_m)`` per GT instance, points (N, 2) metres, N >= 2.
        pred: ``(class_id, score, points_m)`` per prediction, points (N, 2) metres; a
            prediction with fewer than 2 points is dropped.
    """

    gt: Sequence[tuple[int, np.ndarray]]
    pred: Sequence[tuple[int, float, np.ndarray]]


@dataclass(frozen=True)
class EvalResult:
    """Average precision per class and threshold.

    Attributes:
        class_names: K class names, index = class id.
        thresholds: T Chamfer thresholds in metres.
        ap: (K, T) AP per class and threshold, in [0, 1].
        num_gt: (K,) number of GT instances per class.
        num_pred: (K,) number of evaluated predictions per class.
    """

    class_names: tuple[str, ...]
    thresholds: tuple[float, ...]
    ap: np.ndarray
    num_gt: np.ndarray
    num_pred: np.ndarray

    @property
    def ap_per_class(self) -> np.ndarray:
        """(K,) AP per class, the mean over thresholds."""
        return self.ap.mean(axis=1)

    @property
    def mean_ap(self) -> float:
        """mAP: the mean of :attr:`ap_per_class` over all classes."""
        return float(self.ap_per_class.mean())

    def as_dict(self) -> dict:
        """Plain JSON-ready dictionary (floats, ints, nested by class name)."""
        classes = {}
        for k, name in enumerate(self.class_names):
            classes[name] = {
                'ap': float(self.ap_per_class[k]),
                'ap_by_threshold': {
                    f'{tau:g}': float(self.ap[k, t]) for t, tau in enumerate(self.thresholds)},
                'num_gt': int(self.num_gt[k]),
                'num_pred': int(self.num_pred[k]),
            }
        return {'mAP': self.mean_ap, 'thresholds_m': list(self.thresholds), 'classes': classes}


def frame_from_elements(
        gt: Sequence[MapElement], pred: Sequence[MapElement]) -> EvalFrame:
    """Build an :class:`EvalFrame` from map elements (GT scores are ignored)."""
    return EvalFrame(
        gt=[(int(e.category), np.asarray(e.points_m)) for e in gt],
        pred=[(int(e.category), float(e.score), np.asarray(e.points_m)) for e in pred],
    )


def chamfer_distance(pred_points: np.ndarray, gt_points: np.ndarray) -> np.ndarray:
    """Symmetric Chamfer distance of paired point sets, batched.

    Args:
        pred_points: (N, P, 2) float, metres.
        gt_points: (N, R, 2) float, metres.

    Returns:
        (N,) float64: 0.5 * (mean_i min_j D_ij + mean_j min_i D_ij) per pair.
    """
    return _chamfer_and_nearest(pred_points, gt_points)[0]


def _chamfer_and_nearest(pred_points: np.ndarray,
                         gt_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`chamfer_distance` plus (N, P) the index of each pred point's nearest GT point."""
    out = np.empty(pred_points.shape[0])
    nearest = np.zeros(pred_points.shape[:2], dtype=np.int64)
    for start in range(0, pred_points.shape[0], _PAIR_CHUNK):
        a = pred_points[start:start + _PAIR_CHUNK]
        b = gt_points[start:start + _PAIR_CHUNK]
        # (n, P, R) squared distances; min before sqrt is exact because sqrt is monotone.
        dx = a[:, :, None, 0] - b[:, None, :, 0]
        dy = a[:, :, None, 1] - b[:, None, :, 1]
        sq = dx * dx + dy * dy
        arg = sq.argmin(axis=2)  # (n, P)
        nearest[start:start + _PAIR_CHUNK] = arg
        pred_to_gt = np.sqrt(np.take_along_axis(sq, arg[..., None], axis=2)[..., 0]).mean(axis=1)
        gt_to_pred = np.sqrt(sq.min(axis=1)).mean(axis=1)
        out[start:start + _PAIR_CHUNK] = 0.5 * (pred_to_gt + gt_to_pred)
    return out, nearest


def average_precision(recalls: np.ndarray, precisions: np.ndarray) -> float:
    """VOC "area" AP: area under the monotone precision envelope (MapTR ``mode='area'``).

    Args:
        recalls: (M,) cumulative recall, non-decreasing.
        precisions: (M,) cumulative precision.
    """
    mrec = np.concatenate([[0.0], recalls, [1.0]])
    mpre = np.concatenate([[0.0], precisions, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    steps = np.nonzero(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1]))


class _Flat(NamedTuple):
    """All instances of all frames, flattened; ``key`` = frame * K + class."""

    points: np.ndarray  # (L, 100, 2) resampled, metres
    key: np.ndarray  # (L,) int64
    cls: np.ndarray  # (L,) int64
    score: np.ndarray  # (L,) float64 (ones for GT)


def _flatten(frames: Sequence[EvalFrame], num_classes: int, is_gt: bool,
             first_frame: int = 0) -> _Flat:
    """Flatten ``frames``; ``first_frame`` only offsets the frame numbers in error messages."""
    lines, keys, classes, scores = [], [], [], []
    for f_local, frame in enumerate(frames):
        f = first_frame + f_local
        items = frame[0] if is_gt else frame[1]
        for item in items:
            if is_gt:
                cls, pts = item
                score = 1.0
            else:
                cls, score, pts = item
            pts = np.asarray(pts, dtype=np.float64)
            if not is_gt and (pts.ndim != 2 or pts.shape[0] < 2):
                continue  # MapTR get_cls_results: len(pts) < 2 -> skipped
            if pts.ndim != 2 or pts.shape[0] < 2 or pts.shape[1] != 2:
                kind = 'GT' if is_gt else 'prediction'
                raise InputError(f'{kind} points in frame {f} must be (N >= 2, 2), '
                                 f'got shape {pts.shape}')
            if not 0 <= int(cls) < num_classes:
                raise InputError(f'class id {cls} in frame {f} outside [0, {num_classes})')
            if not np.isfinite(score):
                raise InputError(f'non-finite prediction score {score} in frame {f}')
            lines.append(pts)
            keys.append(f_local * num_classes + int(cls))
            classes.append(int(cls))
            scores.append(float(score))
    return _Flat(
        points=resample_polylines(lines, NUM_SAMPLE_POINTS),
        key=np.asarray(keys, dtype=np.int64),
        cls=np.asarray(classes, dtype=np.int64),
        score=np.asarray(scores, dtype=np.float64),
    )


def _candidate_pairs(pred: _Flat, gt: _Flat) -> tuple[np.ndarray, np.ndarray]:
    """All (pred, gt) index pairs of the same frame and class, gt indices ascending per pred."""
    gt_order = np.argsort(gt.key, kind='stable')
    sorted_keys = gt.key[gt_order]
    lo = np.searchsorted(sorted_keys, pred.key, side='left')
    hi = np.searchsorted(sorted_keys, pred.key, side='right')
    counts = hi - lo
    pred_idx = np.repeat(np.arange(len(pred.key)), counts)
    # Offset of each pair inside its prediction's run of GTs.
    run_start = np.repeat(np.cumsum(counts) - counts, counts)
    within = np.arange(len(pred_idx)) - run_start
    gt_idx = gt_order[np.repeat(lo, counts) + within]
    return pred_idx, gt_idx


def _best_gt(pred: _Flat, gt: _Flat, max_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Best GT per prediction and its CD; CD = inf where no pair can be a TP at any tau.

    Returns:
        best_gt (M,) int64 GT index (-1 when none) and best_cd (M,) float64 metres.
    """
    num_pred = len(pred.key)
    best_gt = np.full(num_pred, -1, dtype=np.int64)
    best_cd = np.full(num_pred, np.inf)
    pred_idx, gt_idx = _candidate_pairs(pred, gt)
    if len(pred_idx) == 0:
        return best_gt, best_cd
    # Exact pruning: CD >= the same Chamfer form with each side's points measured to the other
    # side's bounding box instead of its points.
    pred_lo, pred_hi = pred.points.min(axis=1), pred.points.max(axis=1)
    gt_lo, gt_hi = gt.points.min(axis=1), gt.points.max(axis=1)
    bound = 0.5 * (_mean_box_distance(pred.points, pred_idx, gt_lo[gt_idx], gt_hi[gt_idx])
                   + _mean_box_distance(gt.points, gt_idx, pred_lo[pred_idx], pred_hi[pred_idx]))
    near = bound <= max_threshold
    pred_idx, gt_idx = pred_idx[near], gt_idx[near]
    cd, nearest = _chamfer_and_nearest(pred.points[pred_idx], gt.points[gt_idx])
    close = cd <= max_threshold
    pred_idx, gt_idx, cd = pred_idx[close], gt_idx[close], cd[close]
    # The 2 m buffer pre-filter, only where it can change a decision.
    hits = buffers_intersect(pred.points[pred_idx], gt.points[gt_idx], nearest[close])
    pred_idx, gt_idx, cd = pred_idx[hits], gt_idx[hits], cd[hits]
    if len(cd) == 0:
        return best_gt, best_cd
    # Per prediction the smallest CD; ties go to the lowest GT index (MapTR's argmax).
    order = np.lexsort((gt_idx, cd, pred_idx))
    first = np.unique(pred_idx[order], return_index=True)[1]
    chosen = order[first]
    best_gt[pred_idx[chosen]] = gt_idx[chosen]
    best_cd[pred_idx[chosen]] = cd[chosen]
    return best_gt, best_cd


def _mean_box_distance(points: np.ndarray, idx: np.ndarray, box_lo: np.ndarray,
                       box_hi: np.ndarray) -> np.ndarray:
    """Mean distance of the points of lines ``idx`` to paired boxes, (n,), batched."""
    out = np.empty(len(idx))
    for start in range(0, len(idx), 4 * _PAIR_CHUNK):
        sl = slice(start, start + 4 * _PAIR_CHUNK)
        pts = points[idx[sl]]  # (n, P, 2)
        gap = np.maximum(0.0, np.maximum(box_lo[sl, None] - pts, pts - box_hi[sl, None]))
        out[sl] = np.hypot(gap[..., 0], gap[..., 1]).mean(axis=1)
    return out


def evaluate(
        frames: Sequence[EvalFrame],
        class_names: Sequence[str] = CLASS_NAMES,
        thresholds: Sequence[float] = (0.5, 1.0, 1.5),
) -> EvalResult:
    """Chamfer AP over a set of frames, the MapTR protocol (see the module docstring).

    Args:
        frames: one :class:`EvalFrame` (or ``(gt, pred)`` tuple) per frame, metres.
        class_names: K names; class ids index them.
        thresholds: Chamfer distance thresholds tau in metres, each > 0.

    Returns:
        The :class:`EvalResult`.

    Raises:
        InputError: on a class id outside [0, K), a non-finite score or point, a GT with
            fewer than 2 points, or a non-positive threshold.
    """
    thresholds = tuple(float(t) for t in thresholds)
    if not thresholds or min(thresholds) <= 0:
        raise InputError(f'thresholds must be positive metres, got {thresholds}')
    num_classes = len(class_names)
    frames = list(frames)
    # Matching is per frame, so frames are processed in chunks; GT indices become global.
    parts, gt_classes, gt_offset = [], [], 0
    for start in range(0, len(frames), _FRAME_CHUNK):
        chunk = frames[start:start + _FRAME_CHUNK]
        gt = _flatten(chunk, num_classes, is_gt=True, first_frame=start)
        pred = _flatten(chunk, num_classes, is_gt=False, first_frame=start)
        chunk_gt, chunk_cd = _best_gt(pred, gt, max(thresholds))
        chunk_gt = np.where(chunk_gt >= 0, chunk_gt + gt_offset, -1)
        parts.append((chunk_gt, chunk_cd, pred.score, pred.cls))
        gt_classes.append(gt.cls)
        gt_offset += len(gt.cls)
    if parts:
        best_gt, best_cd, score, pred_cls = (np.concatenate(x) for x in zip(*parts, strict=True))
        gt_cls = np.concatenate(gt_classes)
    else:
        best_gt = pred_cls = gt_cls = np.zeros(0, dtype=np.int64)
        best_cd = score = np.zeros(0)
    num_gt = np.bincount(gt_cls, minlength=num_classes)
    num_pred = np.bincount(pred_cls, minlength=num_classes)
    # One global stable order by descending score serves both the per-frame greedy step and
    # the pooled per-class ranking (MapTR sorts per frame, then per class; same order).
    order = np.argsort(-score, kind='stable')
    ap = np.zeros((num_classes, len(thresholds)))
    for t, tau in enumerate(thresholds):
        tp = np.zeros(len(order), dtype=bool)  # indexed by rank
        eligible = np.nonzero(best_cd[order] <= tau)[0]
        # The highest-ranked eligible prediction per GT claims it; later ones are FP.
        claims = np.unique(best_gt[order[eligible]], return_index=True)[1]
        tp[eligible[claims]] = True
        ranked_cls = pred_cls[order]
        for k in range(num_classes):
            if num_gt[k] == 0:
                continue
            tp_k = tp[ranked_cls == k]
            tp_cum = np.cumsum(tp_k)
            fp_cum = np.cumsum(~tp_k)
            recalls = tp_cum / num_gt[k]
            precisions = tp_cum / np.maximum(tp_cum + fp_cum, 1)
            ap[k, t] = average_precision(recalls, precisions)
    return EvalResult(
        class_names=tuple(class_names), thresholds=thresholds, ap=ap,
        num_gt=num_gt, num_pred=num_pred)
