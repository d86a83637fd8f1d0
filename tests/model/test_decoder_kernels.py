"""Inference kernels of the decoder and view transform against the reference modules.

The packed attention (``aggregation.attend_grouped``), the short-axis softmax
(``deformable_attention.last_axis_softmax``) and the BEV input cache run where no gradient is
recorded; with gradients the modules run ``nn.MultiheadAttention``, ``softmax(-1)`` and the
reference samplers. Both must give the same outputs (docs/model.md "`small_lite`: decoder and
view-transform kernels").
"""

import pytest
import torch
from model_helpers import random_images, ring_rig, tiny_config

from insmapper_ros.model import aggregation
from insmapper_ros.model.aggregation import FeatureAggregation, attend_grouped, can_pack
from insmapper_ros.model.decoder import DecoderLayer
from insmapper_ros.model.deformable_attention import last_axis_softmax
from insmapper_ros.model.insmapper import build_model
from insmapper_ros.model.preprocess import preprocess_frame


def _attention(seed: int = 0) -> torch.nn.MultiheadAttention:
    torch.manual_seed(seed)
    attn = torch.nn.MultiheadAttention(16, 4, batch_first=True).eval()
    with torch.no_grad():
        attn.in_proj_bias.uniform_(-0.5, 0.5)
        attn.out_proj.bias.uniform_(-0.5, 0.5)
    return attn


def _reference(attn, qk, value):
    """``attn`` on the (S0 * S1, L, d) sequences of (S0, L, S1, d) inputs, reshaped back."""
    outer, length, inner, dims = qk.shape
    seq = qk.transpose(1, 2).reshape(outer * inner, length, dims)
    val = value.transpose(1, 2).reshape(outer * inner, length, dims)
    out = attn(seq, seq, val, need_weights=False)[0]
    return out.view(outer, inner, length, dims).transpose(1, 2)


@pytest.mark.parametrize('shape', [(2, 5, 3, 16), (3, 4, 1, 16), (1, 7, 1, 16)])
def test_packed_attention_equals_multihead_attention(shape):
    attn = _attention()
    gen = torch.Generator().manual_seed(1)
    qk, value = torch.randn(shape, generator=gen), torch.randn(shape, generator=gen)
    with torch.no_grad():
        assert can_pack(attn, qk, value)
        expected = _reference(attn, qk, value)
        got = attend_grouped(attn, qk, value)
    assert got.shape == shape
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=1e-5)
    # a sequence is one (s0, s1): changing another sequence's inputs leaves it alone
    if shape[2] > 1:
        changed = value.clone()
        changed[:, :, 1:] += 1.0
        with torch.no_grad():
            other = attend_grouped(attn, qk, changed)
        torch.testing.assert_close(other[:, :, 0], got[:, :, 0], atol=1e-6, rtol=1e-5)
        assert not torch.allclose(other[:, :, 1], got[:, :, 1], atol=1e-3)


def test_packed_attention_under_bf16_autocast_is_within_bf16_rounding():
    attn = _attention()
    gen = torch.Generator().manual_seed(2)
    qk, value = torch.randn(2, 6, 3, 16, generator=gen), torch.randn(2, 6, 3, 16, generator=gen)
    with torch.no_grad():
        reference = _reference(attn, qk, value)
        with torch.autocast('cpu', dtype=torch.bfloat16):
            expected = _reference(attn, qk, value)
            got = attend_grouped(attn, qk, value)
    assert got.dtype == expected.dtype == torch.bfloat16
    # outputs of magnitude < 3: bf16 keeps 8 bits, so a few 1e-2 of the fp32 values
    torch.testing.assert_close(got.float(), expected.float(), atol=0.03, rtol=0.02)
    torch.testing.assert_close(got.float(), reference, atol=0.06, rtol=0.04)


def test_attention_keeps_the_reference_under_autograd_and_with_dropout(monkeypatch):
    attn = _attention()
    qk = torch.randn(2, 5, 3, 16)
    packed = []
    monkeypatch.setattr(aggregation, '_packed_attention',
                        lambda *args: packed.append(1) or _reference(*args))
    out = attend_grouped(attn, qk, qk)  # parameters require grad: the reference
    assert out.grad_fn is not None and not packed
    with torch.no_grad():
        attend_grouped(attn, qk, qk)
    assert packed == [1]
    training = torch.nn.MultiheadAttention(16, 4, dropout=0.1, batch_first=True).train()
    with torch.no_grad():
        assert not can_pack(training, qk)
        assert can_pack(training.eval(), qk)


@pytest.mark.parametrize('dtype', [torch.float32, torch.bfloat16])
@pytest.mark.parametrize('length', [4, 15])
def test_last_axis_softmax_equals_softmax_in_float32(dtype, length):
    gen = torch.Generator().manual_seed(3)
    logits = (torch.randn(2, 9, 3, length, generator=gen) * 4.0).to(dtype)
    got = last_axis_softmax(logits)
    assert got.dtype == torch.float32 and got.shape == logits.shape
    torch.testing.assert_close(got, logits.float().softmax(-1), atol=1e-6, rtol=1e-5)
    # a non-contiguous input (a transposed view) gives the same
    strided = logits.transpose(0, 1).contiguous().transpose(0, 1)
    torch.testing.assert_close(last_axis_softmax(strided), got, atol=0, rtol=0)


@pytest.mark.parametrize('mode', ['full', 'across_instances', 'decoupled'])
def test_decoder_layer_inference_kernels_equal_the_reference(mode):
    torch.manual_seed(4)
    points = 4
    aggregation_module = FeatureAggregation('inner', points, 16, 4, 0.1, 0.0)
    layer = DecoderLayer(16, 32, 4, 2, aggregation_module, False, 0.0, self_attention=mode,
                         points_per_instance=points).eval()
    content, pos = torch.randn(2, 5 * points, 16), torch.randn(2, 5 * points, 16)
    bev, ref = torch.randn(2, 6 * 8, 16), torch.rand(2, 5 * points, 2)
    expected = layer(content, pos, bev, (6, 8), ref)  # parameters require grad: references
    assert expected.grad_fn is not None
    with torch.no_grad():
        got = layer(content, pos, bev, (6, 8), ref)
    torch.testing.assert_close(got, expected.detach(), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize('self_attention', ['full', 'across_instances'])
def test_whole_model_inference_kernels_equal_the_reference_kernels(self_attention):
    torch.manual_seed(5)
    config = tiny_config(self_attention=self_attention)
    model = build_model(config).eval()
    model.view_transform.rig_cache = True
    ks, ts = ring_rig(config.input.num_cameras)
    images = random_images(config.input.num_cameras, seed=6)
    tensor, projections = preprocess_frame(images, ks, ts, config.input)
    expected = model(tensor[None], projections[None])  # gradients: every reference kernel
    with torch.no_grad():
        got = model(tensor[None], projections[None])
        again = model(tensor[None], projections[None])  # the BEV inputs from the cache
    for output in (got, again):
        torch.testing.assert_close(output.pred_points, expected.pred_points.detach(),
                                   atol=1e-5, rtol=0)
        torch.testing.assert_close(output.pred_logits, expected.pred_logits.detach(),
                                   atol=1e-4, rtol=0)
    # the cache follows a change of the BEV query weights
    with torch.no_grad():
        model.view_transform.bev_queries.weight.mul_(0.5)
        changed = model(tensor[None], projections[None])
    model.view_transform.rig_cache = False
    with torch.no_grad():
        uncached = model(tensor[None], projections[None])
    torch.testing.assert_close(changed.pred_points, uncached.pred_points, atol=0, rtol=0)
    assert not torch.equal(changed.pred_points, got.pred_points)
