"""evaluation.predict runs on the frame cache alone and sees what the trainer's validation saw."""

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'training'))
from training_helpers import make_bags, tiny_model_config  # noqa: E402

from insmapper_ros.bags.frame_cache import FrameCache  # noqa: E402
from insmapper_ros.evaluation.predict import (  # noqa: E402
    _model_input,
    predict_dataset,
    score_predictions,
)
from insmapper_ros.model.bev_frame import BevFrame  # noqa: E402
from insmapper_ros.model.insmapper import build_model  # noqa: E402
from insmapper_ros.training.dataset import BagDataset  # noqa: E402


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    return make_bags(tmp_path_factory.mktemp('worlds') / 'w', '2:3', poses=3)[0]


def test_model_input_is_the_unaugmented_training_sample(bag):
    config = tiny_model_config()
    frames, dataset = FrameCache([bag], config), BagDataset([bag], config)
    assert len(frames) == len(dataset) == 3
    for i in range(len(frames)):
        images, projections = _model_input(frames, i, BevFrame.default(config.bev_frame))
        sample = dataset.sample(i)
        torch.testing.assert_close(images, sample.images, rtol=0, atol=0)
        torch.testing.assert_close(projections, sample.projections, rtol=0, atol=0)


def test_predictions_and_scores_match_on_cache_and_dataset(bag):
    config = tiny_model_config()
    torch.manual_seed(0)
    model = build_model(config)
    model.train()
    frames, dataset = FrameCache([bag], config), BagDataset([bag], config)
    device = torch.device('cpu')
    on_cache = predict_dataset(model, frames, device, batch_size=2)
    assert model.training  # the previous mode is restored
    on_dataset = predict_dataset(model, dataset, device, batch_size=3)
    assert len(on_cache) == len(on_dataset) == 3
    assert [len(p) for p in on_cache] == [len(p) for p in on_dataset]
    assert all(on_cache)
    for a, b in zip(on_cache, on_dataset, strict=True):
        for ea, eb in zip(a, b, strict=True):
            assert ea.category == eb.category
            np.testing.assert_allclose(ea.points_m, eb.points_m, atol=1e-5)
    assert (score_predictions(frames, on_cache).as_dict()
            == score_predictions(dataset, on_dataset).as_dict())
