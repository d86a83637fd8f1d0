"""Evaluation of an imported MapTR checkpoint: its BEV frame, its raw-image preprocessing and
its three classes.

``predict_dataset`` (``insmapper eval --checkpoint`` and validation) must give the node's map:
the same elements as :class:`~insmapper_ros.model.mapper.MapPredictor` on the same frame, which the
MapTR end-to-end test holds against MapTR's own outputs.
"""

import numpy as np
import pytest
import torch

from insmapper_ros.bags.frame_cache import FrameCache
from insmapper_ros.evaluation.cli import main as eval_main
from insmapper_ros.evaluation.predict import predict_dataset, scoring_pairs
from insmapper_ros.model.mapper import MapPredictor
from tests.model.maptr_helpers import imported_maptr_nano


@pytest.fixture(scope='module')
def maptr(tmp_path_factory):
    root = tmp_path_factory.mktemp('maptr')
    model = imported_maptr_nano(root / 'maptr_nano.safetensors')
    # rendered at 320 x 180 so that MapTR-nano's 0.2 scale leaves 64 x 36 pixels
    from insmapper_ros.convert.make_worlds import main as make_worlds
    assert make_worlds(['--seeds', '5:6', '--poses', '1', '--out', str(root / 'w'),
                        '--width', '320', '--height', '180', '--quiet']) == 0
    bag = sorted(p.parent for p in (root / 'w').glob('*/metadata.yaml'))[0]
    return model.eval(), root / 'maptr_nano.safetensors', bag


def test_predict_dataset_gives_the_predictors_map_in_base_link(maptr):
    torch.set_num_threads(1)
    model, _, bag = maptr
    frames = FrameCache([bag], model.config)
    frame = frames.frame(0)
    # raw images: MapTR's preprocessing normalises before it resizes
    assert frame.images[0].shape[:2] == (180, 320)
    ours = predict_dataset(model, frames, torch.device('cpu'), batch_size=1)[0]
    predictor = MapPredictor(model, device='cpu')
    expected = predictor.predict(list(frame.images), frame.intrinsics, frame.base_from_optical)
    assert len(ours) == len(expected) == 50
    assert all(a.category == b.category for a, b in zip(ours, expected, strict=True))
    np.testing.assert_allclose(np.concatenate([e.points_m for e in ours]),
                               np.concatenate([e.points_m for e in expected]), atol=1e-4)
    # in base_link: the lidar-frame BEV (60 m along its y) covers base_link x, not y
    points = np.concatenate([e.points_m for e in ours])
    assert np.abs(points[:, 0]).max() > 16 and np.abs(points[:, 1]).max() <= 15.5


def test_eval_cli_scores_a_three_class_model_on_its_classes(maptr, capsys):
    _, checkpoint, bag = maptr
    assert eval_main(['--gt', str(bag), '--checkpoint', str(checkpoint), '--threads', '1']) == 0
    table = capsys.readouterr().out
    assert 'boundary' in table and 'centerline' not in table


def test_scoring_pairs_leave_out_the_ground_truth_of_classes_the_model_lacks(maptr):
    model, _, bag = maptr
    frames = FrameCache([bag], model.config)
    full = frames.frame(0).ground_truth
    assert any(e.category == 3 for e in full)  # the world has centerlines
    pairs, class_names = scoring_pairs(frames, [[]])
    assert class_names == ('divider', 'ped_crossing', 'boundary')
    gt, predictions = pairs[0]
    assert predictions == []
    assert [e.category for e in gt] == [e.category for e in full if e.category < 3]
    assert len(gt) < len(full)
