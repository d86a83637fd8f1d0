"""EfficientNet-Lite0: ImageNet weights load strictly, strides, "same" padding, freezing."""

import math

import pytest
import torch
import torch.nn.functional as F

from insmapper_ros.errors import CheckpointError, ConfigError
from insmapper_ros.model.backbone import ResNet, build_backbone, load_pretrained
from insmapper_ros.model.config import BackboneConfig, preset
from insmapper_ros.model.efficientnet import (
    EfficientNetLite0,
    SameConv2d,
    imagenet_weights_path,
    load_imagenet_weights,
)
from insmapper_ros.model.insmapper import build_model


@pytest.fixture(scope='module')
def imagenet():
    return torch.load(imagenet_weights_path(), map_location='cpu', weights_only=True)


@pytest.mark.parametrize(('stride', 'channels', 'cells'),
                         [(16, 112, (11, 20)), (32, 320, (6, 10))])
def test_imagenet_weights_load_strictly_at_both_strides(imagenet, stride, channels, cells):
    model = EfficientNetLite0(stride)
    load_imagenet_weights(model, imagenet)
    for key, value in model.state_dict().items():
        assert torch.equal(value, imagenet[key]), key
    with torch.no_grad():
        out = model.eval()(torch.randn(1, 3, 176, 320))
    # 176 rows at stride 32 give ceil(176 / 32) = 6 rows ("same" padding from the real size).
    assert out.shape == (1, channels, *cells) and model.out_channels == channels
    assert sum(p.numel() for p in EfficientNetLite0(32).parameters()) == pytest.approx(2.96e6,
                                                                                        rel=0.01)


def test_weights_with_a_missing_or_misshaped_key_are_refused_by_name(imagenet):
    broken = dict(imagenet)
    del broken['_blocks.3._bn1.weight']
    with pytest.raises(CheckpointError, match=r'_blocks\.3\._bn1\.weight'):
        load_imagenet_weights(EfficientNetLite0(16), broken)
    broken = dict(imagenet, **{'_conv_stem.weight': torch.zeros(16, 3, 3, 3)})
    with pytest.raises(CheckpointError, match='_conv_stem.weight'):
        load_imagenet_weights(EfficientNetLite0(16), broken)


@pytest.mark.parametrize('size', [11, 12, 13, 176])
@pytest.mark.parametrize(('kernel', 'stride', 'groups'), [(5, 2, 1), (3, 1, 2), (5, 1, 2)])
def test_same_padding_matches_tensorflow(size, kernel, stride, groups):
    # stride 1 (symmetric padding, passed to the convolution) and stride 2 (the odd pixel at
    # the bottom / right for even totals: an explicit pad) against TensorFlow's rule
    torch.manual_seed(0)
    conv = SameConv2d(2, 4, kernel, stride, groups=groups)
    x = torch.randn(1, 2, size, size + 3)
    out = conv(x)
    expected_rows = math.ceil(size / stride)
    assert out.shape[-2:] == (expected_rows, math.ceil((size + 3) / stride))
    # TensorFlow pads total = (out - 1) * s + k - in, the odd pixel at the bottom/right.
    pads = []
    for n in (size, size + 3):
        total = max((math.ceil(n / stride) - 1) * stride + kernel - n, 0)
        pads.append((total // 2, total - total // 2))
    manual = F.conv2d(F.pad(x, (*pads[1], *pads[0])), conv.weight, conv.bias, stride,
                      groups=groups)
    assert torch.allclose(out, manual, atol=1e-6)


def test_asymmetric_same_padding_keeps_the_layout_and_the_gradient():
    # the stride-2 pads are written in the input's memory format (the fast path is channels-last)
    torch.manual_seed(0)
    conv = SameConv2d(4, 4, 3, 2, groups=4, bias=False)
    x = torch.randn(2, 4, 12, 16)
    reference = F.conv2d(F.pad(x, (0, 1, 0, 1)), conv.weight, None, 2, groups=4)
    for layout in (torch.contiguous_format, torch.channels_last):
        leaf = x.clone(memory_format=layout).requires_grad_(True)
        out = conv(leaf)
        torch.testing.assert_close(out, reference)
        out.sum().backward()
        expected = x.clone().requires_grad_(True)  # x itself never requires grad
        F.conv2d(F.pad(expected, (0, 1, 0, 1)), conv.weight, None, 2, groups=4).sum().backward()
        torch.testing.assert_close(leaf.grad, expected.grad)
    assert conv(x.contiguous(memory_format=torch.channels_last)).is_contiguous(
        memory_format=torch.channels_last)


def test_frozen_stages_and_batch_statistics():
    free = EfficientNetLite0(16, frozen_stages=-1, norm_eval=False).train()
    assert all(p.requires_grad for p in free.parameters())
    before = free._bn0.running_mean.clone()
    free(torch.randn(2, 3, 64, 96))
    assert not torch.equal(before, free._bn0.running_mean)  # batch statistics are used
    frozen = EfficientNetLite0(16, frozen_stages=2, norm_eval=False).train()
    assert not frozen._conv_stem.weight.requires_grad and not frozen._bn0.training
    assert not any(p.requires_grad for p in frozen._blocks[2].parameters())  # stage 1
    assert all(p.requires_grad for p in frozen._blocks[3].parameters())  # stage 2
    with pytest.raises(ConfigError, match='out_stride'):
        EfficientNetLite0(8)


def test_config_switch_builds_each_backbone_and_refuses_resnet_pretraining():
    lite = build_backbone(BackboneConfig(name='efficientnet_lite0', out_stride=16,
                                         frozen_stages=-1, norm_eval=False))
    assert isinstance(lite, EfficientNetLite0) and lite.out_stride == 16
    c4 = build_backbone(BackboneConfig(depth=18, out_stride=16))
    assert isinstance(c4, ResNet) and not hasattr(c4, 'layer4') and c4.out_channels == 256
    assert c4(torch.randn(1, 3, 64, 96)).shape[-2:] == (4, 6)
    with pytest.raises(ConfigError, match='pretrained'):
        BackboneConfig(depth=18, pretrained=True)
    with pytest.raises(ConfigError, match='frozen_stages'):
        BackboneConfig(frozen_stages=5)
    with pytest.raises(ConfigError, match='ImageNet'):
        load_pretrained(c4)


def test_small_lite_preset_projects_onto_the_stride_16_grid():
    config = preset('small_lite')
    assert config.queries.num_instances >= 50 and config.input.mean == (127.0,) * 3
    torch.manual_seed(0)
    model = build_model(config)
    assert model.view_transform.feature_stride == 16
    assert not any(layer.self_attn.dropout for layer in model.decoder.layers)
    assert build_model(preset('small')).decoder.layers[0].self_attn.dropout == 0.1
