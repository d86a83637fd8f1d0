"""Decoder self-attention variants: ``full``, ``across_instances``, ``decoupled`` (MapTRv2)."""

import dataclasses

import pytest
import torch
from model_helpers import tiny_config

from insmapper_ros.errors import ConfigError
from insmapper_ros.model.config import AuxConfig, DecoderConfig
from insmapper_ros.model.decoder import DecoderLayer
from insmapper_ros.model.insmapper import build_model
from insmapper_ros.model.outputs import ONE_TO_MANY_POINTS

Q, P, D, HEADS = 5, 4, 16, 4


def _layer(mode: str) -> DecoderLayer:
    torch.manual_seed(0)
    return DecoderLayer(D, 32, HEADS, 2, None, False, 0.0, self_attention=mode,
                        points_per_instance=P).eval()


def _masked_full(attn: torch.nn.MultiheadAttention, content: torch.Tensor, pos: torch.Tensor,
                 allowed: torch.Tensor) -> torch.Tensor:
    """The attention over all Q*P queries with only the ``allowed`` (Q*P, Q*P) pairs."""
    qk = content + pos
    return attn(qk, qk, content, attn_mask=~allowed, need_weights=False)[0]


def _pairs():
    index = torch.arange(Q * P)
    instance, point = index // P, index % P
    same_point = point[:, None] == point[None, :]
    same_instance = instance[:, None] == instance[None, :]
    return same_point, same_instance


def test_across_instances_is_full_attention_restricted_to_one_point_index():
    layer = _layer('across_instances')
    content, pos = torch.randn(2, Q * P, D), torch.randn(2, Q * P, D)
    same_point, _ = _pairs()
    expected = layer.norm_self(content + _masked_full(layer.self_attn, content, pos, same_point))
    torch.testing.assert_close(layer._self_attend(content, pos), expected, atol=1e-5, rtol=1e-5)


def test_decoupled_attends_across_instances_then_within_each_instance():
    layer = _layer('decoupled')
    content, pos = torch.randn(2, Q * P, D), torch.randn(2, Q * P, D)
    same_point, same_instance = _pairs()
    first = layer.norm_self(content + _masked_full(layer.self_attn, content, pos, same_point))
    second = layer.norm_self_intra(
        first + _masked_full(layer.self_attn_intra, first, pos, same_instance))
    torch.testing.assert_close(layer._self_attend(content, pos), second, atol=1e-5, rtol=1e-5)


def test_across_instances_mixes_only_queries_of_the_same_point_index():
    layer = _layer('across_instances')
    content, pos = torch.randn(1, Q * P, D), torch.randn(1, Q * P, D)
    changed = content.clone()
    changed[0, 2 * P + 1] += 1.0  # point 1 of instance 2
    diff = (layer._self_attend(content, pos)
            - layer._self_attend(changed, pos)).abs().amax(-1)[0].view(Q, P)
    assert torch.all(diff[:, 1] > 1e-6)
    assert torch.all(diff[:, [0, 2, 3]] == 0)


def test_across_instances_keeps_the_tensors_of_full_and_decoupled_adds_its_own():
    full = set(build_model(tiny_config()).state_dict())
    across = set(build_model(tiny_config(self_attention='across_instances')).state_dict())
    decoupled = set(build_model(tiny_config(self_attention='decoupled')).state_dict())
    assert across == full
    extra = decoupled - full
    assert extra and full <= decoupled
    assert all('.self_attn_intra.' in k or '.norm_self_intra.' in k for k in extra)


@pytest.mark.parametrize('mode', ['across_instances', 'decoupled'])
def test_model_with_the_variant_trains_with_one_to_many_queries(mode):
    config = tiny_config(self_attention=mode)
    config = dataclasses.replace(config, aux=AuxConfig(one_to_many_groups=2))
    model = build_model(config).train()
    images = torch.randn(1, 6, 3, 64, 96)
    projections = torch.eye(4).repeat(1, 6, 1, 1)
    out = model(images, projections)
    loss = (out.pred_points.sum() + out.pred_logits.sum()
            + out.extras[ONE_TO_MANY_POINTS].float().sum())
    loss.backward()
    grad = model.decoder.layers[0].self_attn.in_proj_weight.grad
    assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0


def test_unknown_self_attention_is_refused_by_name():
    with pytest.raises(ConfigError, match="decoder.self_attention.*'sparse'"):
        DecoderConfig(self_attention='sparse')
    with pytest.raises(ConfigError, match='points per instance'):
        DecoderLayer(D, 32, HEADS, 2, None, False, 0.0, self_attention='decoupled')
