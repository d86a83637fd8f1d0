import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'training'))
from training_helpers import make_bags, tiny_model_config  # noqa: E402

from insmapper_ros.bags import BagWriter, read_ground_truth  # noqa: E402
from insmapper_ros.evaluation.cli import main as eval_main  # noqa: E402
from insmapper_ros.evaluation.cli import match_by_stamp  # noqa: E402

PRED_TOPIC = '/insmapper_node/map_elements'
ELEMENTS_TYPE = 'insmapper_msgs/msg/MapElementArray'


@pytest.fixture(scope='module')
def gt_bag(tmp_path_factory):
    bag = make_bags(tmp_path_factory.mktemp('worlds') / 'w', '1:2', poses=2)[0]
    gt = read_ground_truth(bag)
    assert len(gt) == 2
    assert {e.category for elements in gt.values() for e in elements} == {0, 1, 2, 3}
    return bag


def _write_predictions(path, frames, topics=(PRED_TOPIC,)):
    from msg_conversions.map_elements import elements_to_msg

    with BagWriter(path) as writer:
        for topic in topics:
            writer.add_topic(topic, ELEMENTS_TYPE)
        for stamp, elements in sorted(frames.items()):
            for topic in topics:
                writer.write(topic, stamp, elements_to_msg(elements, writer.types, stamp,
                                                           'base_link'))
    return path


def test_perfect_predictions_score_map_one(gt_bag, tmp_path, capsys):
    gt = read_ground_truth(gt_bag)
    # the node stamps outputs with its image set, 15 ms after the sample here
    pred = {stamp + 15_000_000: elements for stamp, elements in gt.items()}
    bag = _write_predictions(tmp_path / 'pred', pred)
    out = tmp_path / 'eval.json'
    assert eval_main(['--gt', str(gt_bag), '--predictions', str(bag), '--json', str(out)]) == 0
    result = json.loads(out.read_text())
    assert result['chamfer']['mAP'] == pytest.approx(1.0)
    for name in ('divider', 'ped_crossing', 'boundary', 'centerline'):
        assert result['chamfer']['classes'][name]['ap'] == pytest.approx(1.0)
    assert result['meta']['matched'] == 2
    assert 'topo' in result
    text = capsys.readouterr().out
    assert 'mean' in text and '100.00' in text


def test_a_dropped_frame_costs_recall(gt_bag, tmp_path):
    gt = read_ground_truth(gt_bag)
    first = min(gt)
    bag = _write_predictions(tmp_path / 'pred', {first: gt[first]})
    out = tmp_path / 'eval.json'
    assert eval_main(['--gt', str(gt_bag), '--predictions', str(bag), '--json', str(out),
                      '--no-topo']) == 0
    result = json.loads(out.read_text())
    assert 0.0 < result['chamfer']['mAP'] < 1.0
    assert result['meta'] == {**result['meta'], 'gt_frames': 2, 'matched': 1}


def test_clear_errors(gt_bag, tmp_path, capsys):
    gt = read_ground_truth(gt_bag)
    late = _write_predictions(tmp_path / 'late', {s + 5_000_000_000: e for s, e in gt.items()})
    assert eval_main(['--gt', str(gt_bag), '--predictions', str(late)]) == 1
    assert 'no prediction stamp lies within 0.1 s' in capsys.readouterr().err
    # a bag without ground truth as --gt
    assert eval_main(['--gt', str(late), '--predictions', str(late)]) == 1
    assert 'has no ground truth' in capsys.readouterr().err
    two = _write_predictions(tmp_path / 'two', gt, topics=(PRED_TOPIC, '/other/map_elements'))
    assert eval_main(['--gt', str(gt_bag), '--predictions', str(two)]) == 1
    assert '--pred-topic' in capsys.readouterr().err
    assert eval_main(['--gt', str(gt_bag), '--predictions', str(two), '--pred-topic',
                      '/other/map_elements', '--no-topo']) == 0


def test_match_by_stamp_takes_the_closest_within_the_window():
    gt = {100: ['a'], 200: ['b']}
    pred = {105: ['p1'], 110: ['p2'], 400: ['p3']}
    frames, matched = match_by_stamp(gt, pred, window_ns=20)
    assert matched == 1
    assert frames == [(['a'], ['p1']), (['b'], [])]


def test_checkpoint_mode_runs_the_model(gt_bag, tmp_path):
    import torch

    from insmapper_ros.model.checkpoint import save_checkpoint
    from insmapper_ros.model.insmapper import build_model

    torch.manual_seed(0)
    ckpt = tmp_path / 'tiny.safetensors'
    save_checkpoint(build_model(tiny_model_config()), ckpt)
    out = tmp_path / 'eval.json'
    assert eval_main(['--gt', str(gt_bag), '--checkpoint', str(ckpt), '--json', str(out),
                      '--device', 'cpu', '--threads', '1']) == 0
    result = json.loads(out.read_text())
    assert result['meta']['gt_frames'] == 2
    # random weights: every class predicted (top-50 of 12 x 4 scores), nothing right
    assert sum(c['num_pred'] for c in result['chamfer']['classes'].values()) == 2 * 48
    assert 0.0 <= result['chamfer']['mAP'] < 0.5
