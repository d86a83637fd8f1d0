"""The inference fast path (docs/model.md "Fast path"): same outputs as the plain path.

The fast path folds BatchNorm into the convolutions, caches the GKT gather plan per rig and feeds
channels-last images; in fp32 it must give the plain path's raw outputs within 1e-4 (normalised
points and logits; measured differences are around 1e-6). ``auto`` precision and the bf16
accuracy check on the shipped checkpoint are here too.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from model_helpers import random_images, ring_rig, tiny_config
from torch import nn

from insmapper_ros.errors import ConfigError
from insmapper_ros.model import mapper as mapper_module
from insmapper_ros.model.config import BackboneConfig, InputConfig
from insmapper_ros.model.gkt import GKTViewTransformer
from insmapper_ros.model.insmapper import build_model
from insmapper_ros.model.mapper import (
    MapPredictor,
    fold_batch_norms,
    inference_model,
    resolve_precision,
)
from insmapper_ros.model.preprocess import preprocess_frame

ROOT = Path(__file__).resolve().parents[2]
CHECKPOINT = ROOT / 'insmapper_ros' / 'checkpoints' / 'insmapper_small_lite.safetensors'
SAMPLE_BAG = ROOT / 'bags' / 'sample_nuscenes'
TOLERANCE = 1e-4


def lite_config():
    """The tiny test model with the small_lite backbone (EfficientNet-Lite0, stride 16)."""
    config = tiny_config()
    return config.replace(
        backbone=BackboneConfig(name='efficientnet_lite0', out_stride=16, frozen_stages=-1,
                                norm_eval=False),
        input=dataclasses.replace(config.input, mean=(127.0,) * 3, std=(128.0,) * 3))


def trained_looking(config, seed=0):
    """A model whose BatchNorms have non-trivial statistics and affine parameters."""
    torch.manual_seed(seed)
    model = build_model(config).eval()
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, nn.BatchNorm2d):
                module.running_mean.uniform_(-0.5, 0.5)
                module.running_var.uniform_(0.5, 2.0)
                module.weight.uniform_(0.5, 1.5)
                module.bias.uniform_(-0.2, 0.2)
    return model


@pytest.fixture(scope='module')
def frame():
    ks, ts = ring_rig(6)
    return random_images(6), ks, ts


def assert_outputs_close(a, b, atol=TOLERANCE):
    torch.testing.assert_close(a.pred_points, b.pred_points, atol=atol, rtol=0)
    torch.testing.assert_close(a.pred_logits, b.pred_logits, atol=atol, rtol=0)
    for x, y in zip(a.aux_outputs, b.aux_outputs, strict=True):
        torch.testing.assert_close(x.pred_points, y.pred_points, atol=atol, rtol=0)


@pytest.mark.parametrize('config', [tiny_config(), lite_config()], ids=['resnet', 'lite'])
def test_fast_path_equals_plain_path(config, frame):
    model = trained_looking(config)
    plain = MapPredictor(model, device='cpu', fast=False)
    fast = MapPredictor(model, device='cpu')
    assert fast.fast and not plain.fast
    assert_outputs_close(fast.predict_raw(*frame), plain.predict_raw(*frame))
    assert_outputs_close(fast.predict_raw(*frame), plain.predict_raw(*frame))  # cached rig
    # the predictor's own model is untouched: every BatchNorm still there, same state dict keys
    assert fast.model is model
    assert any(isinstance(m, nn.BatchNorm2d) for m in model.modules())
    assert set(model.state_dict()) == set(build_model(config).state_dict())


@pytest.mark.parametrize('config', [tiny_config(), lite_config()], ids=['resnet', 'lite'])
def test_every_backbone_batch_norm_is_folded(config):
    model = trained_looking(config)
    count = sum(isinstance(m, nn.BatchNorm2d) for m in model.modules())
    fast = inference_model(model)
    assert count > 5
    assert not any(isinstance(m, nn.BatchNorm2d) for m in fast.modules())
    assert sum(isinstance(m, nn.BatchNorm2d) for m in model.modules()) == count
    assert fast.view_transform.rig_cache and not model.view_transform.rig_cache


def test_batch_norm_in_training_mode_is_not_folded():
    block = nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4))
    assert fold_batch_norms(block) == 0 and isinstance(block[1], nn.BatchNorm2d)
    block.eval()
    x = torch.randn(2, 3, 8, 8)
    with torch.no_grad():
        block[1].running_mean.fill_(0.3)
        block[1].running_var.fill_(2.0)
        expected = block(x)
        assert fold_batch_norms(block) == 1 and isinstance(block[1], nn.Identity)
        torch.testing.assert_close(block(x), expected, atol=1e-5, rtol=0)


def test_rig_cache_follows_a_calibration_change(frame, monkeypatch):
    model = trained_looking(tiny_config())
    fast = MapPredictor(model, device='cpu')
    plain = MapPredictor(model, device='cpu', fast=False)
    calls = []
    original = GKTViewTransformer.rig_geometry

    def counting(self, *args):
        calls.append(self.rig_cache)
        return original(self, *args)

    plans = []
    original_plan = fast._runner.view_transform.layers[0].cross_attn.gather_plan

    def counting_plan(*args):
        plans.append(1)
        return original_plan(*args)

    monkeypatch.setattr(GKTViewTransformer, 'rig_geometry', counting)
    monkeypatch.setattr(fast._runner.view_transform.layers[0].cross_attn, 'gather_plan',
                        counting_plan)
    images, ks, ts = frame
    fast.predict_raw(images, ks, ts)
    fast.predict_raw(random_images(6, seed=3), ks, ts)  # other images, same rig: cached
    assert calls == [True, True] and len(plans) == 1
    moved = ts.copy()
    moved[:, 0, 3] += 0.5  # every camera half a metre forward
    assert_outputs_close(fast.predict_raw(images, ks, moved), plain.predict_raw(images, ks, moved))
    assert len(plans) == 2
    scaled = ks.copy()
    scaled[:, 0, 0] *= 1.2
    assert_outputs_close(fast.predict_raw(images, scaled, ts),
                         plain.predict_raw(images, scaled, ts))
    assert len(plans) == 3


def test_rig_cache_is_off_in_training_mode(frame):
    model = trained_looking(tiny_config())
    model.view_transform.rig_cache = True
    model.train()
    images, projections = preprocess_frame(*frame, model.config.input)
    model(images[None], projections[None])
    assert model.view_transform._cached_rig is None


def test_channels_last_preprocessing_has_the_same_values(frame):
    config = InputConfig(num_cameras=6, height=64, width=96)
    a, pa = preprocess_frame(*frame, config)
    b, pb = preprocess_frame(*frame, config, channels_last=True)
    assert a.is_contiguous() and b.is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(a, b) and torch.equal(pa, pb)


def test_auto_precision(monkeypatch):
    cpu = torch.device('cpu')
    monkeypatch.setattr(mapper_module, 'cpu_has_fast_bf16', lambda: True)
    assert resolve_precision('auto', cpu) == 'bf16'
    monkeypatch.setattr(mapper_module, 'cpu_has_fast_bf16', lambda: False)
    assert resolve_precision('auto', cpu) == 'fp32'
    assert resolve_precision('fp32', cpu) == 'fp32' and resolve_precision('bf16', cpu) == 'bf16'
    with pytest.raises(ConfigError, match="precision = 'fp8'"):
        resolve_precision('fp8', cpu)
    predictor = MapPredictor.from_config(tiny_config(), device='cpu', precision='auto')
    assert predictor.precision == 'fp32'


def test_cpu_bf16_probe_falls_back_to_cpuinfo(monkeypatch):
    flags = Path('/proc/cpuinfo').read_text().split() if Path('/proc/cpuinfo').is_file() else []
    expected = 'avx512_bf16' in flags or 'amx_bf16' in flags
    monkeypatch.delattr(torch.cpu, '_is_avx512_bf16_supported', raising=False)
    assert mapper_module.cpu_has_fast_bf16() is expected


@pytest.mark.slow
def test_bf16_costs_at_most_half_a_point_of_map_on_the_sample_bag():
    """Shipped checkpoint, sample bag (40 frames): |mAP(bf16) - mAP(fp32)| <= 0.005."""
    from insmapper_ros.bags.frame_cache import FrameCache
    from insmapper_ros.evaluation.predict import score_predictions

    fp32 = MapPredictor.from_checkpoint(CHECKPOINT, device='cpu', precision='fp32')
    bf16 = MapPredictor(fp32.model, device='cpu', precision='bf16')
    frames = FrameCache([SAMPLE_BAG], fp32.config)
    scores = {}
    for name, predictor in (('fp32', fp32), ('bf16', bf16)):
        predictions = []
        for i in range(len(frames)):
            f = frames.frame(i)
            predictions.append(predictor.predict([np.asarray(im) for im in f.images],
                                                 f.intrinsics, f.base_from_optical))
        scores[name] = score_predictions(frames, predictions).mean_ap
    assert scores['fp32'] > 0.02  # the checkpoint predicts something to lose
    assert abs(scores['bf16'] - scores['fp32']) <= 0.005, scores
