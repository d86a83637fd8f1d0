"""``insmapper eval``: Chamfer AP (0.5 / 1.0 / 1.5 m), mAP and TOPO against bag ground truth.

Two sources of predictions:

- ``--predictions BAG``: a recorded bag of the node's ``~/map_elements``
  (``insmapper_msgs/msg/MapElementArray``; the topic is found by type, or ``--pred-topic``).
  Each prediction message is matched by header stamp to the ground truth
  (``/ground_truth/map_elements``) of the ``--gt`` bags: the node stamps its output with its
  image set's stamp, which lies up to ``--window-s`` after the ground truth's sample time
  (nuScenes: LIDAR_TOP 7-49 ms before the cameras), so a prediction at ``p`` takes the closest
  GT stamp in ``[p - window, p + window]``, each GT at most once. GT frames without a
  prediction are scored with no predictions (a dropped frame costs recall).
- ``--checkpoint CKPT``: run the model over the ``--gt`` bags' frames (decoded and cached by
  :class:`~insmapper_ros.bags.frame_cache.FrameCache`;
  :func:`~insmapper_ros.evaluation.predict.predict_dataset`). JPEGs are decoded as the node
  decodes them by default (reduced to 1/2, 1/4 or 1/8 where that covers twice a letterbox
  model's input, ``input.reduced_decode``), so these numbers and a recording of the node agree;
  ``--full-decode`` decodes at full size, as training and the node with
  ``input.reduced_decode: false`` do.

Prints a table (:func:`~insmapper_ros.evaluation.report.format_table`) and, with ``--json``,
writes the results file (:func:`~insmapper_ros.evaluation.report.write_json`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from insmapper_ros import topics as names
from insmapper_ros.errors import DataError, InsMapperError
from insmapper_ros.map_element import CLASS_NAMES, MapElement

ELEMENTS_TYPE = 'insmapper_msgs/msg/MapElementArray'


def find_prediction_topic(bag: Path, topic: str | None) -> str:
    """The predictions topic of ``bag``: ``topic`` when given, else the one map-element topic.

    Raises:
        DataError: the topic is missing, or none / several candidates exist.
    """
    from insmapper_ros.bags import bag_topics

    topics = bag_topics(bag)
    if topic is not None:
        if topic not in topics:
            raise DataError(f'predictions bag {str(bag)!r} has no topic {topic!r}; '
                            f'topics: {sorted(topics)}')
        return topic
    candidates = [t for t, info in topics.items()
                  if info.msgtype == ELEMENTS_TYPE and t != names.GT_ELEMENTS_TOPIC]
    if len(candidates) != 1:
        raise DataError(f'predictions bag {str(bag)!r}: expected one {ELEMENTS_TYPE} topic '
                        f'besides {names.GT_ELEMENTS_TOPIC}, found {candidates}; '
                        'pass --pred-topic')
    return candidates[0]


def read_gt(bags: list[Path]) -> dict[int, list[MapElement]]:
    """Ground truth of all bags by stamp.

    Raises:
        DataError: when a bag has no ``/ground_truth/map_elements`` messages.
    """
    from insmapper_ros.bags import read_ground_truth

    out: dict[int, list[MapElement]] = {}
    for bag in bags:
        gt = read_ground_truth(bag)
        if not gt:
            raise DataError(f'bag {str(bag)!r} has no ground truth '
                            f'({names.GT_ELEMENTS_TOPIC} is missing or empty)')
        out.update(gt)
    return out


def match_by_stamp(gt: dict[int, list[MapElement]], pred: dict[int, list[MapElement]],
                   window_ns: int) -> tuple[list[tuple[list, list]], int]:
    """Pair predictions with GT frames by stamp; returns ((gt, pred) per GT frame, matched).

    Each prediction takes the closest GT stamp within ``window_ns``; a GT frame claimed by
    several predictions keeps the closest. Unmatched GT frames get no predictions.
    """
    gt_stamps = np.array(sorted(gt), dtype=np.int64)
    best: dict[int, tuple[int, int]] = {}  # gt stamp -> (distance, pred stamp)
    for stamp in pred:
        if not len(gt_stamps):
            break
        i = int(np.argmin(np.abs(gt_stamps - stamp)))
        dist = abs(int(gt_stamps[i]) - stamp)
        if dist <= window_ns and (int(gt_stamps[i]) not in best
                                  or dist < best[int(gt_stamps[i])][0]):
            best[int(gt_stamps[i])] = (dist, stamp)
    frames = [(gt[s], pred[best[s][1]] if s in best else []) for s in sorted(gt)]
    return frames, len(best)


def build_parser() -> argparse.ArgumentParser:
    """Command-line options of ``insmapper eval``."""
    p = argparse.ArgumentParser(
        prog='insmapper eval',
        description='MapTR Chamfer AP (0.5/1.0/1.5 m), mAP and TOPO of predictions against the '
                    'ground truth recorded in bags.')
    p.add_argument('--gt', nargs='+', type=Path, required=True, metavar='BAG',
                   help='bags (or folders of bags) with /ground_truth/map_elements')
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument('--predictions', nargs='+', type=Path, metavar='BAG',
                        help="recorded bags of the node's ~/map_elements")
    source.add_argument('--checkpoint', type=Path, help='run this model over the --gt bags')
    p.add_argument('--pred-topic', default=None, help='predictions topic (default: by type)')
    p.add_argument('--window-s', type=float, default=0.1,
                   help='largest |prediction stamp - GT stamp| for a match, seconds (0.1)')
    p.add_argument('--json', type=Path, default=None, help='write the results here')
    p.add_argument('--no-topo', action='store_true', help='skip TOPO')
    p.add_argument('--device', default='auto', help='auto, cpu or cuda (--checkpoint)')
    p.add_argument('--batch-size', type=int, default=2, help='frames per forward pass')
    p.add_argument('--cache-dir', type=Path, default=None, help='decoded-frame cache folder')
    p.add_argument('--full-decode', action='store_true',
                   help="decode JPEGs at full size (--checkpoint; the node's "
                        'input.reduced_decode: false) instead of reduced, as the node does')
    p.add_argument('--threads', type=int, default=None, help='torch CPU threads')
    return p


def _frames_from_predictions(args: argparse.Namespace, gt_bags: list[Path]):
    from insmapper_ros.bags import read_map_elements

    gt = read_gt(gt_bags)
    pred: dict[int, list[MapElement]] = {}
    for bag in args.predictions:
        pred.update(read_map_elements(bag, find_prediction_topic(bag, args.pred_topic)))
    if not pred:
        raise DataError(f'the predictions bags {[str(b) for b in args.predictions]} hold no '
                        'prediction messages')
    pairs, matched = match_by_stamp(gt, pred, int(args.window_s * 1e9))
    if matched == 0:
        raise DataError(f'no prediction stamp lies within {args.window_s} s of a GT stamp '
                        f'(GT {min(gt)}..{max(gt)}, predictions {min(pred)}..{max(pred)})')
    info = {'gt_frames': len(gt), 'prediction_messages': len(pred), 'matched': matched}
    return pairs, info, CLASS_NAMES


def _frames_from_checkpoint(args: argparse.Namespace, gt_bags: list[Path]):
    import torch

    from insmapper_ros.bags.frame_cache import FrameCache
    from insmapper_ros.evaluation.predict import predict_dataset, scoring_pairs
    from insmapper_ros.model.checkpoint import load_model
    from insmapper_ros.model.mapper import resolve_device

    if args.threads:
        torch.set_num_threads(args.threads)
    model = load_model(args.checkpoint)
    device = resolve_device(args.device)
    frames = FrameCache(gt_bags, model.config, args.cache_dir,
                        reduced_decode=not args.full_decode)
    pairs, class_names = scoring_pairs(
        frames, predict_dataset(model.to(device), frames, device, args.batch_size))
    return pairs, {'gt_frames': len(frames), 'checkpoint': str(args.checkpoint),
                   'preset': model.config.preset,
                   'reduced_decode': frames.decode_min_size is not None}, class_names


def main(argv: list[str] | None = None) -> int:
    """Evaluate; returns 0 on success, 1 on an error (printed)."""
    from insmapper_ros.bags import expand_bags
    from insmapper_ros.evaluation.chamfer_ap import evaluate, frame_from_elements
    from insmapper_ros.evaluation.report import format_table, write_json
    from insmapper_ros.evaluation.topo import evaluate_topo

    args = build_parser().parse_args(argv)
    try:
        gt_bags = expand_bags(args.gt)
        if args.checkpoint is not None:
            pairs, info, class_names = _frames_from_checkpoint(args, gt_bags)
        else:
            pairs, info, class_names = _frames_from_predictions(args, gt_bags)
        frames = [frame_from_elements(g, p) for g, p in pairs]
        result = evaluate(frames, class_names)
        topo = None if args.no_topo else evaluate_topo(frames, class_names)
    except InsMapperError as err:
        print(f'error: {err}', file=sys.stderr)
        return 1
    print(', '.join(f'{k} {v}' for k, v in info.items()))
    print(format_table(result, topo))
    if args.json is not None:
        meta = {**info, 'gt_bags': [str(b) for b in gt_bags]}
        print(f'wrote {write_json(args.json, result, topo, meta)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
