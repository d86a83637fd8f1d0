"""Frozen-backbone training with cached backbone outputs (train.feature_cache)."""

import pytest
import torch
from training_helpers import tiny_model_config, tiny_train_config

from insmapper_ros.errors import ConfigError
from insmapper_ros.model.insmapper import build_model
from insmapper_ros.training.config import TrainConfig
from insmapper_ros.training.dataset import BagDataset, collate
from insmapper_ros.training.feature_cache import BackboneFeatureCache
from insmapper_ros.training.trainer import Trainer

pytestmark = pytest.mark.usefixtures('one_thread')


@pytest.fixture(scope='module')
def dataset(bag):
    return BagDataset([bag], tiny_model_config())


def _state(module):
    return {k: v.clone() for k, v in module.state_dict().items()}


def test_the_backbone_stays_put_while_the_rest_trains(tmp_path, dataset):
    assert len(dataset) == 3
    train = tiny_train_config(max_steps=6, feature_cache=1, photometric=True)
    trainer = Trainer(tiny_model_config(), train, dataset, tmp_path / 'run', show_progress=False)
    model = trainer.model
    backbone, neck = _state(model.backbone), _state(model.neck)
    assert [g['name'] for g in trainer.optimizer.param_groups] == ['head']
    trainer.train()
    # weights and BatchNorm statistics: the backbone ran in eval mode without gradients
    assert all(torch.equal(v, model.backbone.state_dict()[k]) for k, v in backbone.items())
    assert any(not torch.equal(v, model.neck.state_dict()[k]) for k, v in neck.items())
    cache = trainer.feature_cache
    # 6 steps of batch 1 over 3 frames with one variant each: each frame computed once
    assert (cache.misses, cache.hits, len(cache), cache.uncached) == (3, 3, 3, 0)


def test_a_resumed_run_with_the_cache_continues_exactly(tmp_path, dataset):
    config = tiny_model_config()
    train = tiny_train_config(max_steps=6, feature_cache=2, photometric=True)
    straight = Trainer(config, train, dataset, tmp_path / 'a', show_progress=False)
    straight.train()
    split = Trainer(config, train, dataset, tmp_path / 'b', show_progress=False)
    split.train(stop_at=3)
    resumed = Trainer(config, train, dataset, tmp_path / 'b', show_progress=False)
    resumed.train(resume=tmp_path / 'b')  # a fresh cache: the variants are fixed per frame
    a, b = _state(straight.model), _state(resumed.model)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_hit_returns_what_the_backbone_computes(dataset):
    torch.manual_seed(0)
    model = build_model(tiny_model_config()).train()
    cache = BackboneFeatureCache(model.backbone, max_bytes=1 << 30)
    images = collate([dataset.sample(0), dataset.sample(1)])[0]
    first = cache.features([(0, 0), (1, 0)], images)
    again = cache.features([(1, 0), (0, 0)], images.flip(0))
    assert model.backbone.training  # the cache restores the mode it found
    model.backbone.eval()
    with torch.no_grad():
        fresh = model.backbone(images.flatten(0, 1)).view(first.shape)
    assert torch.equal(first, fresh) and torch.equal(again, fresh.flip(0))
    assert (cache.misses, cache.hits) == (2, 2)


def test_over_the_memory_bound_outputs_are_computed_not_stored(dataset):
    model = build_model(tiny_model_config())
    cache = BackboneFeatureCache(model.backbone, max_bytes=1024)
    images = collate([dataset.sample(0)])[0]
    out = [cache.features([(0, 0)], images) for _ in range(2)]
    assert torch.equal(out[0], out[1])
    assert (len(cache), cache.bytes, cache.misses, cache.uncached, cache.hits) == (0, 0, 2, 2, 0)


def test_a_variant_fixes_the_photometric_draw(dataset):
    def images(seed, image_seed):
        return dataset.sample(0, seed, photometric=True, image_seed=image_seed).images

    assert torch.equal(images(1, 5), images(2, 5))  # the sample seed no longer moves pixels
    assert not torch.equal(images(1, 5), images(1, 6))
    assert not torch.equal(images(1, None), images(2, None))  # without a variant it does


def test_the_model_runs_on_a_given_backbone_output(dataset):
    torch.manual_seed(0)
    model = build_model(tiny_model_config()).eval()
    images, projections, _ = collate([dataset.sample(0)])
    with torch.no_grad():
        features = model.backbone(images.flatten(0, 1))
        features = features.view(*images.shape[:2], *features.shape[1:])
        full = model(images, projections)
        given = model(torch.zeros_like(images), projections, backbone_features=features)
    assert torch.equal(full.pred_points, given.pred_points)
    assert torch.equal(full.pred_logits, given.pred_logits)


@pytest.mark.parametrize('changes, message', [
    ({'feature_cache': -1}, r'train.feature_cache = -1 must be >= 0'),
    ({'feature_cache_mb': -5}, r'train.feature_cache_mb = -5 must be >= 0'),
    ({'feature_cache': 2, 'grid_mask': True}, r'feature_cache needs train.grid_mask off'),
])
def test_bad_cache_settings_are_named(changes, message):
    with pytest.raises(ConfigError, match=message):
        TrainConfig(**changes)
