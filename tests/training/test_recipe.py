"""The training recipe: ImageNet backbone weights at the start, precision per device."""

import dataclasses

import pytest
import torch
from training_helpers import tiny_model_config, tiny_train_config

from insmapper_ros.errors import ConfigError
from insmapper_ros.model.config import LITE0_MEAN, LITE0_STD, BackboneConfig
from insmapper_ros.model.efficientnet import imagenet_weights_path
from insmapper_ros.training.dataset import BagDataset
from insmapper_ros.training.trainer import Trainer, _autocast_dtype


def lite_config():
    base = tiny_model_config()
    return base.replace(
        input=dataclasses.replace(base.input, mean=LITE0_MEAN, std=LITE0_STD),
        backbone=BackboneConfig(name='efficientnet_lite0', out_stride=16, frozen_stages=-1,
                                norm_eval=False, pretrained=True))


def test_a_pretrained_backbone_starts_from_imagenet_and_trains(bag, tmp_path, one_thread):
    config = lite_config()
    trainer = Trainer(config, tiny_train_config(max_steps=1), BagDataset([bag], config),
                      tmp_path / 'run', show_progress=False)
    imagenet = torch.load(imagenet_weights_path(), map_location='cpu', weights_only=True)
    backbone = trainer.model.backbone.state_dict()
    assert torch.equal(backbone['_blocks.5._depthwise_conv.weight'],
                       imagenet['_blocks.5._depthwise_conv.weight'])
    stem = trainer.model.backbone._conv_stem.weight.detach().clone()
    trainer.train()
    assert not torch.equal(stem, trainer.model.backbone._conv_stem.weight)  # trained end to end


def test_precision_per_device(monkeypatch):
    import insmapper_ros.training.trainer as trainer_module

    cpu, cuda = torch.device('cpu'), torch.device('cuda')
    monkeypatch.setattr(trainer_module, 'cpu_has_fast_bf16', lambda: False)
    assert _autocast_dtype('auto', cpu) is None and _autocast_dtype('fp32', cpu) is None
    monkeypatch.setattr(trainer_module, 'cpu_has_fast_bf16', lambda: True)
    assert _autocast_dtype('auto', cpu) == torch.bfloat16 and _autocast_dtype('fp32', cpu) is None
    assert _autocast_dtype('bf16', cpu) == torch.bfloat16
    assert _autocast_dtype('fp32', cuda) is None
    with pytest.raises(ConfigError, match='fp16 needs CUDA'):
        _autocast_dtype('fp16', cpu)
