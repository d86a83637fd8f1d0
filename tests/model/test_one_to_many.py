"""One-to-many queries (aux.one_to_many_groups): the one-to-one branch is untouched."""

import math
from pathlib import Path

import pytest
import torch
from model_helpers import random_images, ring_rig, tiny_config

from insmapper_ros.errors import ConfigError
from insmapper_ros.model.aggregation import FeatureAggregation
from insmapper_ros.model.checkpoint import load_model, read_checkpoint
from insmapper_ros.model.config import (
    AuxConfig,
    config_from_dict,
    config_to_dict,
    preset,
)
from insmapper_ros.model.insmapper import build_model
from insmapper_ros.model.outputs import ONE_TO_MANY_LOGITS, ONE_TO_MANY_POINTS
from insmapper_ros.model.preprocess import preprocess_frame

SHIPPED = (Path(__file__).resolve().parents[2] / 'insmapper_ros' / 'checkpoints'
           / 'insmapper_small_lite.safetensors')


def _with_groups(config, groups, weight=1.0):
    return config.replace(aux=AuxConfig(one_to_many_groups=groups, one_to_many_weight=weight))


def _inputs(config, batch=2):
    cams = config.input.num_cameras
    ks, ts = ring_rig(cams)
    images, projections = preprocess_frame(random_images(cams), ks, ts, config.input)
    return (images[None].expand(batch, -1, -1, -1, -1),
            projections[None].expand(batch, -1, -1, -1))


def _pair(groups=3, **switches):
    """A k = 0 and a k > 0 model built under the same seed."""
    base = tiny_config(**switches)
    torch.manual_seed(0)
    plain = build_model(base)
    torch.manual_seed(0)
    many = build_model(_with_groups(base, groups))
    return base, plain, many


def _layers(out):
    return [(a.pred_logits, a.pred_points) for a in out.aux_outputs] + [
        (out.pred_logits, out.pred_points)]


def _assert_same(a, b):
    for (la, pa), (lb, pb) in zip(_layers(a), _layers(b), strict=True):
        torch.testing.assert_close(la, lb, rtol=0, atol=0)
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


def test_config_fields_validate_and_round_trip():
    for bad, match in ((dict(one_to_many_groups=-1), 'one_to_many_groups = -1'),
                       (dict(one_to_many_weight=0.0), 'one_to_many_weight = 0.0'),
                       (dict(one_to_many_weight=-2.0), 'one_to_many_weight = -2.0'),
                       (dict(one_to_many_weight=math.inf), 'one_to_many_weight = inf'),
                       (dict(one_to_many_weight=math.nan), 'one_to_many_weight = nan')):
        with pytest.raises(ConfigError, match=match):
            AuxConfig(**bad)
    with pytest.raises(ConfigError, match='aux.one_to_many_groups'):
        config_from_dict({'aux': {'one_to_many_groups': 1.5}})
    config = _with_groups(tiny_config(), 6, 0.5)
    assert config_from_dict(config_to_dict(config)) == config
    # a config written before the weight existed still reads, with the default weight
    old = config_to_dict(tiny_config())
    del old['aux']['one_to_many_weight']
    assert config_from_dict(old) == tiny_config()
    for name in ('paper_r50', 'small'):
        assert preset(name).aux.one_to_many_groups == 0


@pytest.mark.parametrize('switches', [{}, {'scheme': 'hierarchical'}, {'scheme': 'basic'},
                                      {'aggregation': 'vanilla', 'fusion': 'ffn'}])
def test_train_mode_one_to_one_outputs_equal_those_of_k0(switches):
    """Same seed, train mode (dropout and random blocking on): identical one-to-one outputs."""
    base, plain, many = _pair(3, **switches)
    shared = plain.state_dict()
    extra = {k: v for k, v in many.state_dict().items() if k not in shared}
    assert sorted(extra) == (['one_to_many.point_embed.weight'] if switches.get('scheme')
                             == 'basic' else ['one_to_many.instance_embed.weight'])
    for key, value in shared.items():  # the extra embedding did not move the init of the rest
        torch.testing.assert_close(many.state_dict()[key], value, rtol=0, atol=0)
    plain.train()
    many.train()
    images, projections = _inputs(base)
    torch.manual_seed(1)
    a = plain(images, projections)
    torch.manual_seed(1)
    b = many(images, projections)
    _assert_same(a, b)
    assert set(b.extras) == {ONE_TO_MANY_LOGITS, ONE_TO_MANY_POINTS}
    q, p, k = base.queries.num_instances, base.queries.num_points, base.num_classes
    layers = base.decoder.num_layers
    assert b.extras[ONE_TO_MANY_LOGITS].shape == (layers, 2, 3 * q, k)
    assert b.extras[ONE_TO_MANY_POINTS].shape == (layers, 2, 3 * q, p, 2)
    assert ((b.extras[ONE_TO_MANY_POINTS] >= 0) & (b.extras[ONE_TO_MANY_POINTS] <= 1)).all()


def test_perturbing_the_extra_embeddings_changes_only_the_one_to_many_outputs():
    base, _, many = _pair(2)
    many.train()
    images, projections = _inputs(base, batch=1)
    torch.manual_seed(1)
    a = many(images, projections)
    with torch.no_grad():
        many.one_to_many.instance_embed.weight.add_(
            torch.randn_like(many.one_to_many.instance_embed.weight))
    torch.manual_seed(1)
    b = many(images, projections)
    _assert_same(a, b)
    assert not torch.allclose(a.extras[ONE_TO_MANY_POINTS], b.extras[ONE_TO_MANY_POINTS])
    # and no one-to-one loss reaches them
    b.pred_points.sum().backward(retain_graph=True)
    assert many.one_to_many.instance_embed.weight.grad is None
    b.extras[ONE_TO_MANY_POINTS].sum().backward()
    assert many.one_to_many.instance_embed.weight.grad.abs().sum() > 0


def test_eval_mode_runs_no_extra_queries():
    base, plain, many = _pair(4)
    plain.eval()
    many.eval()
    images, projections = _inputs(base)
    calls = []
    many.one_to_many.register_forward_hook(lambda *args: calls.append(1))
    with torch.no_grad():
        a, b = plain(images, projections), many(images, projections)
    _assert_same(a, b)
    assert b.extras == {} and calls == []
    many.train()
    many(images, projections)
    assert calls == [1]


def test_extra_query_layout_shares_the_point_queries():
    """Extra instance g*Q + i = its own instance embedding + one-to-one instance i's points."""
    for scheme in ('hybrid', 'hierarchical'):
        model = build_model(_with_groups(tiny_config(scheme=scheme), 2))
        q, p = model.config.queries.num_instances, model.config.queries.num_points
        extra = model.one_to_many(model.queries).view(2, q, p, -1)
        own = model.queries().view(q, p, -1)
        instance_o2o = model.queries.instance_embed.weight
        instance_o2m = model.one_to_many.instance_embed.weight.view(2, q, -1)
        for g in range(2):
            torch.testing.assert_close(extra[g] - instance_o2m[g][:, None],
                                       own - instance_o2o[:, None])


def test_fusion_and_aggregation_keep_extra_instances_apart():
    """Changing one extra instance changes only that instance in fusion and aggregation."""
    torch.manual_seed(0)
    model = build_model(_with_groups(tiny_config(), 2)).train()
    q, p, d = (model.config.queries.num_instances, model.config.queries.num_points,
               model.config.embed_dims)
    queries = model.one_to_many(model.queries).detach()[None]  # (1, 2Q*P, 2d)
    changed = queries.clone()
    target = 2 * q - 2  # an instance of the second group
    changed[:, target * p:(target + 1) * p] += 1.0
    model.fusion.eval()  # no dropout in this comparison
    fused = [model.fusion(x[..., :d], x[..., d:]).view(2 * q, p, d) for x in (queries, changed)]
    differs = (fused[0] - fused[1]).abs().amax(dim=(1, 2)) > 0
    assert differs.tolist() == [i == target for i in range(2 * q)]

    aggregation = FeatureAggregation('inner', p, d, 4, epsilon=0.5, dropout=0.0).train()
    content, pos = torch.randn(1, 2 * q * p, d), torch.randn(1, 2 * q * p, d)
    bumped = content.clone()
    bumped[:, target * p:(target + 1) * p] += 1.0
    torch.manual_seed(5)
    out_a = aggregation(content, pos).view(2 * q, p, d)
    torch.manual_seed(5)  # same random blocking draw
    out_b = aggregation(bumped, pos).view(2 * q, p, d)
    differs = (out_a - out_b).abs().amax(dim=(1, 2)) > 1e-6
    assert differs.tolist() == [i == target for i in range(2 * q)]


def test_k0_state_dict_matches_the_shipped_checkpoint():
    if not SHIPPED.is_file():
        pytest.skip(f'no shipped checkpoint at {SHIPPED}')
    stored = read_checkpoint(SHIPPED)
    assert stored.config.aux.one_to_many_groups == 0
    model = load_model(SHIPPED)  # strict: names and shapes
    assert set(model.state_dict()) == set(stored.state_dict)
    assert model.one_to_many is None
    assert not any('one_to_many' in k for k in model.state_dict())


def test_a_k_checkpoint_loads_and_predicts_like_k0(tmp_path):
    from insmapper_ros.model.checkpoint import save_checkpoint

    base, plain, many = _pair(2)
    path = tmp_path / 'o2m.safetensors'
    save_checkpoint(many, path)
    loaded = load_model(path)  # eval mode
    assert loaded.config.aux.one_to_many_groups == 2
    images, projections = _inputs(base, batch=1)
    with torch.no_grad():
        _assert_same(loaded(images, projections), plain.eval()(images, projections))
