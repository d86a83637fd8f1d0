"""Fused EfficientNet-Lite0 convolutions of the inference copy (insmapper_ros/model/fused_conv.py).

The fused backbone must give the BatchNorm-folded plain backbone's output: within float rounding
in fp32 (the plain fp32 depthwise convolutions use another kernel) and within a few bf16 steps
under bf16 autocast (measured: identical; bf16 and fp32 differ by 0.02 of the output's scale),
on even and odd input sizes (odd ones make the stride-2 "same" paddings symmetric, even ones
asymmetric). Under autograd and tracing it runs the wrapped convolution; without oneDNN nothing
is fused.
"""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F
from test_fast_path import lite_config, trained_looking
from torch import nn

from insmapper_ros.model import fused_conv
from insmapper_ros.model import mapper as mapper_module
from insmapper_ros.model.efficientnet import EfficientNetLite0, SameConv2d
from insmapper_ros.model.fused_conv import FusedConv2d
from insmapper_ros.model.mapper import fold_batch_norms, fuse_convolutions

needs_onednn = pytest.mark.skipif(not fused_conv.onednn_fusion_available(),
                                  reason='this torch has no oneDNN')
# 1 stem + block 0 (depthwise, project) + 10 blocks x (expand, depthwise, project)
FUSED_AT_STRIDE_16 = 33


def trained_looking_backbone(module):
    """EfficientNet's initialisation (normal, std sqrt(2 / fan_out), fan_out = k * k * C_out /
    groups: the signal reaches the output; PyTorch's default makes it nearly constant) and
    non-trivial BatchNorms."""
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, nn.Conv2d):
                fan_out = m.kernel_size[0] * m.kernel_size[1] * m.out_channels // m.groups
                m.weight.normal_(0.0, (2.0 / fan_out) ** 0.5)
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)


@pytest.fixture(scope='module')
def backbones():
    """(folded plain backbone, folded and fused copy) with non-trivial BatchNorms."""
    torch.manual_seed(0)
    plain = EfficientNetLite0(16).eval()
    trained_looking_backbone(plain)
    with torch.no_grad():
        fold_batch_norms(plain)
    fused = copy.deepcopy(plain)
    for param in fused.parameters():
        param.requires_grad_(False)
    count = fuse_convolutions(fused)
    return plain, fused, count


def images(height, width, seed=0):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(2, 3, height, width, generator=generator)
    return x.contiguous(memory_format=torch.channels_last)


@needs_onednn
def test_every_convolution_and_relu6_is_fused(backbones):
    plain, fused, count = backbones
    assert count == FUSED_AT_STRIDE_16
    assert sum(isinstance(m, FusedConv2d) for m in fused.modules()) == FUSED_AT_STRIDE_16
    assert not any(isinstance(m, nn.ReLU6) for m in fused.modules())
    relus = [m.activation for m in fused.modules() if isinstance(m, FusedConv2d)]
    assert relus.count(None) == 11  # the project convolutions
    assert sum(isinstance(m, nn.ReLU6) for m in plain.modules()) == 22


@needs_onednn
@pytest.mark.parametrize('size', [(176, 320), (180, 333), (65, 96)])
def test_fused_backbone_equals_the_folded_backbone(backbones, size):
    plain, fused, _ = backbones
    x = images(*size)
    with torch.inference_mode():
        expected = plain(x)
        out = fused(x)
        with torch.autocast('cpu', dtype=torch.bfloat16):
            expected_bf16 = plain(x)
            out_bf16 = fused(x)
    assert out.dtype == torch.float32 and out.shape == expected.shape
    scale = expected.abs().max().item()
    assert scale > 1.0  # a real signal reached the output
    assert (out - expected).abs().max().item() <= 1e-5 * scale
    assert out_bf16.dtype == expected_bf16.dtype == torch.bfloat16
    # 0 measured; 4 bf16 steps (2^-8 each) of the output's scale allowed
    assert (out_bf16.float() - expected_bf16.float()).abs().max().item() <= 4 * 2 ** -8 * scale


@needs_onednn
def test_contiguous_input_and_a_second_size_after_packing(backbones):
    plain, fused, _ = backbones
    with torch.inference_mode():
        for x in (images(64, 96).contiguous(), images(71, 101, seed=1)):
            expected = plain(x)
            assert (fused(x) - expected).abs().max().item() <= 1e-5 * expected.abs().max().item()


@needs_onednn
def test_autograd_and_tracing_run_the_wrapped_convolution():
    torch.manual_seed(0)
    conv = SameConv2d(4, 6, 3, 2)
    fused = FusedConv2d(copy.deepcopy(conv), 'relu6')
    x = torch.randn(1, 4, 10, 12, requires_grad=True)
    out = fused(x)
    assert out.grad_fn is not None
    torch.testing.assert_close(out, F.relu6(conv(x)), atol=0, rtol=0)
    out.sum().backward()
    assert x.grad is not None and fused.conv.weight.grad is not None
    graph = str(torch.jit.trace(fused, x.detach()).inlined_graph)
    assert 'mkldnn::' not in graph and 'aten::_convolution' in graph


@needs_onednn
@pytest.mark.parametrize('kernel', [1, 3])
def test_a_changed_weight_is_repacked(kernel):
    torch.manual_seed(0)
    fused = FusedConv2d(SameConv2d(4, 6, kernel, 1), None)
    x = torch.randn(1, 4, 8, 8)
    with torch.no_grad():
        first = fused(x)
        fused.conv.weight.mul_(2.0)
        second = fused(x)
        torch.testing.assert_close(second, fused.conv(x), atol=1e-5, rtol=1e-5)
    assert (second - first).abs().max() > 0.1


@needs_onednn
def test_a_used_fused_conv_can_be_copied_and_saved(tmp_path):
    torch.manual_seed(0)
    fused = FusedConv2d(SameConv2d(4, 6, 3, 2), 'relu6')
    x = torch.randn(1, 4, 10, 12)
    with torch.inference_mode(), torch.autocast('cpu', dtype=torch.bfloat16):
        expected = fused(x)
        assert fused._weights  # packed
        torch.testing.assert_close(copy.deepcopy(fused)(x), expected, atol=0, rtol=0)
    torch.save(fused, tmp_path / 'fused.pt')
    loaded = torch.load(tmp_path / 'fused.pt', weights_only=False)
    with torch.inference_mode(), torch.autocast('cpu', dtype=torch.bfloat16):
        torch.testing.assert_close(loaded(x), expected, atol=0, rtol=0)


def test_fused_conv_refuses_an_unknown_activation():
    with pytest.raises(ValueError, match="activation = 'gelu'"):
        FusedConv2d(SameConv2d(4, 6, 3), 'gelu')


def test_without_onednn_or_off_the_cpu_nothing_is_fused(monkeypatch):
    torch.manual_seed(0)
    backbone = EfficientNetLite0(16).eval()
    with torch.no_grad():
        fold_batch_norms(backbone)
    on_meta = copy.deepcopy(backbone).to('meta')
    assert fuse_convolutions(on_meta) == 0
    monkeypatch.setattr(mapper_module, 'onednn_fusion_available', lambda: False)
    assert fuse_convolutions(backbone) == 0
    assert not any(isinstance(m, FusedConv2d) for m in backbone.modules())
    assert sum(isinstance(m, nn.ReLU6) for m in backbone.modules()) == 22


@needs_onednn
def test_inference_model_fuses_the_lite_backbone_and_leaves_the_model_alone():
    model = trained_looking(lite_config())
    fast = mapper_module.inference_model(model)
    assert any(isinstance(m, FusedConv2d) for m in fast.backbone.modules())
    assert not any(isinstance(m, FusedConv2d) for m in model.modules())
