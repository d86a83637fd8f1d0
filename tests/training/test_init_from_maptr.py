"""train --init from an imported MapTR checkpoint into InsMapper (its inner-instance modules on).

The MapTR-nano fixture weights (random, ../shared/fixtures/maptr_nano) stand in for a released
checkpoint: the image pathway and every decoder tensor that fits come from MapTR, the InsMapper
modules start fresh, and the report names both.
"""

import dataclasses

import pytest
import torch
from training_helpers import tiny_train_config

from insmapper_ros.errors import CheckpointError
from insmapper_ros.model import preset
from insmapper_ros.model.config import DecoderConfig, QueryConfig
from insmapper_ros.training.dataset import BagDataset
from insmapper_ros.training.trainer import IMAGE_PATHWAY_PREFIXES, Trainer
from tests.model.maptr_helpers import imported_maptr_nano


@pytest.fixture(scope='module')
def maptr_checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp('maptr') / 'maptr_nano.safetensors'
    model = imported_maptr_nano(path)
    return path, {k: v.clone() for k, v in model.state_dict().items()}


def insmapper_from_maptr():
    """maptr_nano with InsMapper's hybrid queries, query fusion and inner aggregation."""
    config = preset('maptr_nano')
    return config.replace(
        preset='insmapper_nano',
        queries=dataclasses.replace(config.queries, scheme=QueryConfig().scheme,
                                    fusion=QueryConfig().fusion),
        decoder=dataclasses.replace(config.decoder, aggregation=DecoderConfig().aggregation,
                                    blocking_epsilon=DecoderConfig().blocking_epsilon))


def test_init_takes_maptr_weights_and_names_the_insmapper_modules(
        maptr_checkpoint, bag, tmp_path, one_thread, capsys):
    path, maptr = maptr_checkpoint
    config = insmapper_from_maptr()
    torch.manual_seed(7)
    trainer = Trainer(config, tiny_train_config(max_steps=1), BagDataset([bag], config),
                      tmp_path / 'run', show_progress=False)
    before = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    report = trainer.init_weights(path)
    after = trainer.model.state_dict()
    pathway = [k for k in after if k.startswith(IMAGE_PATHWAY_PREFIXES)]
    assert len(pathway) > 50 and all(torch.equal(after[k], maptr[k]) for k in pathway)
    assert set(report.taken) >= set(pathway)
    assert all(torch.equal(after[k], maptr[k]) for k in report.taken)
    # the InsMapper modules are new and keep their fresh weights
    assert any('aggregation' in k for k in report.fresh)
    assert any(k.startswith('fusion.') for k in report.fresh)
    assert all(torch.equal(after[k], before[k]) for k in report.fresh)
    assert set(report.taken) | set(report.fresh) == set(after)
    assert not set(report.unused) & set(report.taken)
    printed = capsys.readouterr().out
    assert '[init]' in printed and 'fusion' in printed


def test_init_refuses_another_image_pathway(maptr_checkpoint, bag, tmp_path, one_thread):
    path, _ = maptr_checkpoint
    config = insmapper_from_maptr()
    config = config.replace(view_transform=dataclasses.replace(config.view_transform,
                                                               bev_x=20))
    trainer = Trainer(config, tiny_train_config(max_steps=1), BagDataset([bag], config),
                      tmp_path / 'run', show_progress=False)
    with pytest.raises(CheckpointError, match='view_transform'):
        trainer.init_weights(path)
