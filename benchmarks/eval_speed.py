"""Chamfer AP speed: insmapper_ros.evaluation against a re-implementation of MapTR's evaluator.

The baseline below follows MapTR's own code (hustvl/MapTR,
projects/mmdet3d_plugin/datasets/map_utils/mean_ap.py ``get_cls_results`` / ``eval_map``,
tpfp.py ``custom_tpfp_gen``, tpfp_chamfer.py ``custom_polyline_score``): per-class formatting
with ``LineString.interpolate`` one point at a time, per-threshold per-frame TP/FP with a shapely
buffer per line, an STRtree query and one ``scipy.spatial.distance.cdist`` per intersecting
pair, and the mmdet ``average_precision``. Deviations, none of which change a result: no
multiprocessing ``Pool`` (MapTR uses 24 workers; this machine has 2 cores, both runs are single
process), shapely 2's STRtree returns indices instead of geometries, and no mmcv / pickle dump.

Both evaluators run on the same random frames (about 10 GT and 10 predictions per frame, mixed
classes, some predictions near a GT); the script prints both timings, the ratio, and the largest
AP difference.

Usage: python benchmarks/eval_speed.py [--frames 1000] [--seed 0] [--skip-baseline] [--topo]
(--topo also times insmapper_ros.evaluation.evaluate_topo on the same frames.)
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from scipy.spatial import distance
from shapely.geometry import CAP_STYLE, JOIN_STYLE, LineString
from shapely.strtree import STRtree

from insmapper_ros.evaluation.chamfer_ap import EvalFrame, evaluate
from insmapper_ros.evaluation.topo import evaluate_topo
from insmapper_ros.map_element import CLASS_NAMES

THRESHOLDS = (0.5, 1.0, 1.5)


# ---------------------------------------------------------------- random data


def _random_polyline(rng: np.random.Generator, closed: bool) -> np.ndarray:
    if closed:  # a crossing-like quadrilateral ring, first point repeated
        centre = rng.uniform([-28, -13], [28, 13])
        half = rng.uniform([1.5, 3.0], [3.0, 8.0])
        angle = rng.uniform(0, np.pi)
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * half
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        return corners @ rot.T + centre
    start = rng.uniform([-30, -15], [30, 15])
    heading = rng.uniform(0, 2 * np.pi)
    n = int(rng.integers(5, 40))
    turn = np.cumsum(rng.normal(0, 0.05, n))
    step = rng.uniform(0.5, 1.5)
    steps = step * np.stack([np.cos(heading + turn), np.sin(heading + turn)], axis=1)
    return start + np.concatenate([[[0, 0]], np.cumsum(steps, axis=0)])[:n]


def _resample(points: np.ndarray, n: int) -> np.ndarray:
    line = LineString(points)
    return np.array([line.interpolate(d).coords[0] for d in np.linspace(0, line.length, n)])


def make_frames(num_frames: int, seed: int) -> list[EvalFrame]:
    """Random frames: ~10 GT and ~10 predictions (20 points each, as the model outputs)."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(num_frames):
        gt = []
        for _ in range(int(rng.integers(6, 15))):
            cls = int(rng.integers(0, len(CLASS_NAMES)))
            gt.append((cls, _random_polyline(rng, closed=cls == 1)))
        pred = []
        for _ in range(int(rng.integers(6, 15))):
            if gt and rng.random() < 0.7:  # a noisy detection of some GT, sometimes mislabelled
                cls, src = gt[int(rng.integers(0, len(gt)))]
                if rng.random() < 0.1:
                    cls = int(rng.integers(0, len(CLASS_NAMES)))
                pts = _resample(src, 20) + rng.normal(0, rng.uniform(0.05, 1.2), (20, 2))
                pts += rng.normal(0, 0.5, 2)
            else:
                cls = int(rng.integers(0, len(CLASS_NAMES)))
                pts = _resample(_random_polyline(rng, closed=cls == 1), 20)
            pred.append((cls, float(rng.random()), pts))
        frames.append(EvalFrame(gt=gt, pred=pred))
    return frames


# ---------------------------------------------------------------- MapTR baseline


def maptr_get_cls_results(frame: EvalFrame, class_id: int, num_sample: int = 100):
    cls_gens, cls_scores = [], []
    for cls, score, pts in frame.pred:
        if cls == class_id:
            if len(pts) < 2:
                continue
            line = LineString(pts)
            line_pts = np.array(line.coords)
            if line_pts.shape[0] == num_sample:
                sampled_points = line_pts
            else:
                distances = np.linspace(0, line.length, num_sample)
                sampled_points = np.array([list(line.interpolate(d).coords)
                                           for d in distances]).reshape(-1, 2)
            cls_gens.append(sampled_points)
            cls_scores.append(score)
    num_res = len(cls_gens)
    if num_res > 0:
        cls_gens = np.stack(cls_gens).reshape(num_res, -1)
        cls_scores = np.array(cls_scores)[:, np.newaxis]
        cls_gens = np.concatenate([cls_gens, cls_scores], axis=-1)
    else:
        cls_gens = np.zeros((0, num_sample * 2 + 1))
    cls_gts = []
    for cls, pts in frame.gt:
        if cls == class_id:
            line = LineString(pts)
            distances = np.linspace(0, line.length, num_sample)
            sampled_points = np.array([list(line.interpolate(d).coords)
                                       for d in distances]).reshape(-1, 2)
            cls_gts.append(sampled_points)
    num_gts = len(cls_gts)
    if num_gts > 0:
        cls_gts = np.stack(cls_gts).reshape(num_gts, -1)
    else:
        cls_gts = np.zeros((0, num_sample * 2))
    return cls_gens, cls_gts


def maptr_polyline_score(pred_lines, gt_lines, linewidth=2.0):
    num_preds, num_gts = len(pred_lines), len(gt_lines)
    pred_shapely = [LineString(i).buffer(linewidth, cap_style=CAP_STYLE.flat,
                                         join_style=JOIN_STYLE.mitre) for i in pred_lines]
    gt_shapely = [LineString(i).buffer(linewidth, cap_style=CAP_STYLE.flat,
                                       join_style=JOIN_STYLE.mitre) for i in gt_lines]
    tree = STRtree(pred_shapely)
    matrix = np.full((num_preds, num_gts), -100.0)
    for i, pline in enumerate(gt_shapely):
        for pred_id in tree.query(pline):  # shapely 2: indices, not geometries
            if pred_shapely[pred_id].intersects(pline):
                dist_mat = distance.cdist(pred_lines[pred_id], gt_lines[i], 'euclidean')
                valid_ab = dist_mat.min(-1).mean()
                valid_ba = dist_mat.min(-2).mean()
                matrix[pred_id, i] = -(valid_ba + valid_ab) / 2
    return matrix


def maptr_tpfp(gen_lines, gt_lines, threshold):
    threshold = -threshold
    num_gens, num_gts = gen_lines.shape[0], gt_lines.shape[0]
    tp = np.zeros(num_gens, dtype=np.float32)
    fp = np.zeros(num_gens, dtype=np.float32)
    if num_gts == 0:
        fp[...] = 1
        return tp, fp
    if num_gens == 0:
        return tp, fp
    gen_scores = gen_lines[:, -1]
    matrix = maptr_polyline_score(gen_lines[:, :-1].reshape(num_gens, -1, 2),
                                  gt_lines.reshape(num_gts, -1, 2))
    matrix_max = matrix.max(axis=1)
    matrix_argmax = matrix.argmax(axis=1)
    sort_inds = np.argsort(-gen_scores)
    gt_covered = np.zeros(num_gts, dtype=bool)
    for i in sort_inds:
        if matrix_max[i] >= threshold:
            matched_gt = matrix_argmax[i]
            if not gt_covered[matched_gt]:
                gt_covered[matched_gt] = True
                tp[i] = 1
            else:
                fp[i] = 1
        else:
            fp[i] = 1
    return tp, fp


def maptr_average_precision(recalls, precisions):
    recalls, precisions = recalls[np.newaxis, :], precisions[np.newaxis, :]
    zeros = np.zeros((1, 1), dtype=recalls.dtype)
    ones = np.ones((1, 1), dtype=recalls.dtype)
    mrec = np.hstack((zeros, recalls, ones))
    mpre = np.hstack((zeros, precisions, zeros))
    for i in range(mpre.shape[1] - 1, 0, -1):
        mpre[:, i - 1] = np.maximum(mpre[:, i - 1], mpre[:, i])
    ind = np.where(mrec[0, 1:] != mrec[0, :-1])[0]
    return float(np.sum((mrec[0, ind + 1] - mrec[0, ind]) * mpre[0, ind + 1]))


def maptr_evaluate(frames: list[EvalFrame]) -> np.ndarray:
    """(K, T) AP, MapTR's format_res_gt_by_classes + eval_map per threshold."""
    cls_gens, cls_gts = {}, {}
    for k, name in enumerate(CLASS_NAMES):
        gens, gts = zip(*[maptr_get_cls_results(f, k) for f in frames], strict=True)
        cls_gens[name], cls_gts[name] = gens, gts
    aps = np.zeros((len(CLASS_NAMES), len(THRESHOLDS)))
    for t, thr in enumerate(THRESHOLDS):
        for k, name in enumerate(CLASS_NAMES):
            pairs = zip(cls_gens[name], cls_gts[name], strict=True)
            tpfp = [maptr_tpfp(g, gt, thr) for g, gt in pairs]
            tp, fp = tuple(zip(*tpfp, strict=True))
            num_gts = sum(b.shape[0] for b in cls_gts[name])
            cls_gen = np.vstack(cls_gens[name])
            sort_inds = np.argsort(-cls_gen[:, -1])
            tp = np.cumsum(np.hstack(tp)[sort_inds], axis=0)
            fp = np.cumsum(np.hstack(fp)[sort_inds], axis=0)
            eps = np.finfo(np.float32).eps
            recalls = tp / np.maximum(num_gts, eps)
            precisions = tp / np.maximum((tp + fp), eps)
            aps[k, t] = maptr_average_precision(recalls, precisions)
    return aps


# ---------------------------------------------------------------- main


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--frames', type=int, default=1000)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--skip-baseline', action='store_true')
    parser.add_argument('--topo', action='store_true')
    args = parser.parse_args()
    torch.set_num_threads(1)

    frames = make_frames(args.frames, args.seed)
    n_gt = sum(len(f.gt) for f in frames)
    n_pred = sum(len(f.pred) for f in frames)
    print(f'{args.frames} frames, {n_gt} GT, {n_pred} predictions')

    start = time.perf_counter()
    ours = evaluate(frames, thresholds=THRESHOLDS)
    ours_s = time.perf_counter() - start
    print(f'insmapper_ros.evaluation.evaluate: {ours_s:.2f} s, mAP {ours.mean_ap:.6f}')
    if args.topo:
        start = time.perf_counter()
        topo = evaluate_topo(frames)
        print(f'insmapper_ros.evaluation.evaluate_topo: {time.perf_counter() - start:.2f} s, '
              f'TOPO {topo.topo:.4f}')
    if args.skip_baseline:
        return
    start = time.perf_counter()
    ref = maptr_evaluate(frames)
    ref_s = time.perf_counter() - start
    print(f'MapTR re-implementation:           {ref_s:.2f} s, mAP {ref.mean(1).mean():.6f}')
    print(f'speed-up: {ref_s / ours_s:.1f}x')
    print('AP (ours / MapTR) per class, thresholds', THRESHOLDS)
    for k, name in enumerate(CLASS_NAMES):
        row = '  '.join(f'{ours.ap[k, t]:.6f}/{ref[k, t]:.6f}' for t in range(len(THRESHOLDS)))
        print(f'  {name:13s} {row}')
    print(f'max |AP difference|: {np.abs(ours.ap - ref).max():.2e}')


if __name__ == '__main__':
    main()
