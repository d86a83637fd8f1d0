"""Trainer steps with one-to-many queries (aux.one_to_many_groups > 0)."""

import csv
import json

import pytest
import torch
from training_helpers import tiny_model_config, tiny_train_config

from insmapper_ros.errors import CheckpointError
from insmapper_ros.model.config import AuxConfig, config_to_dict
from insmapper_ros.training.dataset import BagDataset
from insmapper_ros.training.trainer import Trainer

pytestmark = pytest.mark.usefixtures('one_thread')


def _config(groups=2, weight=1.0):
    return tiny_model_config().replace(
        aux=AuxConfig(one_to_many_groups=groups, one_to_many_weight=weight))


def test_total_includes_weighted_o2m_losses(tmp_path, bag):
    config = _config(groups=2, weight=0.5)
    trainer = Trainer(config, tiny_train_config(max_steps=2), BagDataset([bag], config),
                      tmp_path / 'run', show_progress=False)
    losses, _, _ = trainer.train_step()
    o2o = sum(v for k, v in losses.items() if k != 'loss' and not k.startswith('o2m.'))
    o2m_parts = sum(v for k, v in losses.items() if k.startswith('o2m.') and k != 'o2m.loss')
    assert {'o2m.loss_cls', 'o2m.loss_pts', 'o2m.loss_dir', 'o2m.d0.loss_cls'} <= set(losses)
    assert losses['o2m.loss'] > 0
    assert losses['o2m.loss'] == pytest.approx(o2m_parts, rel=1e-5)
    assert losses['loss'] == pytest.approx(o2o + losses['o2m.loss'], rel=1e-5)
    # the same step at weight 1: the o2m terms double, the one-to-one terms do not move
    torch.manual_seed(0)
    again = Trainer(_config(groups=2, weight=1.0), tiny_train_config(max_steps=2),
                    BagDataset([bag], config), tmp_path / 'run1', show_progress=False)
    losses1, _, _ = again.train_step()
    assert losses1['o2m.loss'] == pytest.approx(2 * losses['o2m.loss'], rel=1e-5)
    assert losses1['loss_cls'] == pytest.approx(losses['loss_cls'], rel=1e-6)


def test_overfitting_one_frame_with_one_to_many_decreases_the_loss(tmp_path, bag):
    config = _config(groups=2)
    one = BagDataset([bag], config)
    one._index = one._index[:1]  # a single frame
    train = tiny_train_config(max_steps=30, lr=2e-3, warmup_steps=0, photometric=False,
                              checkpoint_every=1000, log_every=1)
    Trainer(config, train, one, tmp_path / 'run', show_progress=False).train()
    with (tmp_path / 'run' / 'train.csv').open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 30 and 'o2m.loss' in rows[0] and 'o2m.d0.loss_pts' in rows[0]
    for key in ('loss', 'o2m.loss', 'loss_pts'):
        first, last = float(rows[0][key]), sum(float(r[key]) for r in rows[-5:]) / 5
        assert last < 0.7 * first, (key, first, last)


def test_a_state_from_before_the_weight_field_resumes(tmp_path, bag):
    """States hold the config as JSON; one without ``aux.one_to_many_weight`` still loads."""
    config = tiny_model_config()
    trainer = Trainer(config, tiny_train_config(max_steps=1), BagDataset([bag], config),
                      tmp_path / 'run', show_progress=False)
    trainer.train()
    state_path = next((tmp_path / 'run' / 'checkpoints').glob('*.state.pt'))
    state = torch.load(state_path, weights_only=True)
    old = config_to_dict(config)
    del old['aux']['one_to_many_weight']
    state['model_config'] = json.dumps(old)
    torch.save(state, state_path)
    resumed = Trainer(config, tiny_train_config(max_steps=1), BagDataset([bag], config),
                      tmp_path / 'run2', show_progress=False)
    resumed.load(state_path)
    assert resumed.step == 1
    with pytest.raises(CheckpointError, match='another model config'):
        Trainer(_config(), tiny_train_config(max_steps=1), BagDataset([bag], config),
                tmp_path / 'run3', show_progress=False).load(state_path)


def test_the_shipped_o2m_training_yaml_is_the_small_recipe_plus_the_groups():
    from pathlib import Path

    from insmapper_ros.training.config import load_train_config

    folder = Path(__file__).resolve().parents[2] / 'insmapper_ros' / 'config'
    model, train = load_train_config(folder / 'train_small_o2m.yaml')
    small, small_train = load_train_config(folder / 'train_small.yaml')
    assert model.aux.one_to_many_groups > 0 and model.aux.one_to_many_weight == 1.0
    assert model.replace(aux=small.aux) == small and train == small_train
