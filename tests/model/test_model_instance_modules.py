import pytest
import torch

from insmapper_ros.errors import ConfigError
from insmapper_ros.model.aggregation import FeatureAggregation, random_blocking_mask
from insmapper_ros.model.queries import QueryFusion, QueryGenerator

Q, P, D = 3, 4, 16


def _perturb_instance(x: torch.Tensor, instance: int) -> torch.Tensor:
    y = x.clone()
    rows = slice(instance * P, (instance + 1) * P)
    y[:, rows] += torch.randn_like(y[:, rows])
    return y


@pytest.mark.parametrize('epsilon', [0.0, 0.5])
def test_inner_aggregation_in_eval_mixes_only_within_an_instance(epsilon):
    torch.manual_seed(0)
    agg = FeatureAggregation('inner', P, D, 4, epsilon, dropout=0.0).eval()
    content, pos = torch.randn(2, Q * P, D), torch.randn(2, Q * P, D)
    out = agg(content, pos)
    out2 = agg(_perturb_instance(content, 1), pos)
    changed = (out - out2).abs().amax(-1)[0].view(Q, P)
    assert torch.all(changed[1] > 1e-6)
    assert torch.all(changed[[0, 2]] == 0)


def test_vanilla_aggregation_mixes_across_instances():
    torch.manual_seed(0)
    agg = FeatureAggregation('vanilla', P, D, 4, 0.0, dropout=0.0).eval()
    content, pos = torch.randn(2, Q * P, D), torch.randn(2, Q * P, D)
    diff = (agg(content, pos) - agg(_perturb_instance(content, 1), pos)).abs().amax(-1)
    assert torch.all(diff[0].view(Q, P)[[0, 2]] > 1e-6)


def test_random_blocking_only_in_training_and_never_on_the_diagonal():
    gen = torch.Generator().manual_seed(0)
    assert random_blocking_mask(10, P, 0.5, training=False) is None
    assert random_blocking_mask(10, P, 0.0, training=True) is None
    mask = random_blocking_mask(2000, P, 0.5, training=True, generator=gen)
    assert mask.shape == (2000, P, P) and mask.dtype == torch.bool
    assert not mask.diagonal(dim1=1, dim2=2).any()
    off_diagonal = mask[:, ~torch.eye(P, dtype=torch.bool)].float().mean().item()
    assert 0.45 < off_diagonal < 0.55


def test_random_blocking_changes_training_outputs_but_not_eval_outputs():
    torch.manual_seed(0)
    agg = FeatureAggregation('inner', P, D, 4, 0.5, dropout=0.0)
    content, pos = torch.randn(1, Q * P, D), torch.randn(1, Q * P, D)
    agg.train()
    assert not torch.allclose(agg(content, pos), agg(content, pos))
    assert torch.isfinite(agg(content, pos)).all()
    agg.eval()
    torch.testing.assert_close(agg(content, pos), agg(content, pos))


def test_near_total_blocking_leaves_self_attention_and_no_nan():
    torch.manual_seed(0)
    agg = FeatureAggregation('inner', P, D, 4, 0.999999, dropout=0.0).train()
    content, pos = torch.randn(1, Q * P, D), torch.randn(1, Q * P, D)
    out = agg(content, pos)
    assert torch.isfinite(out).all()
    # each query sees only itself, so perturbing a neighbour in its instance changes nothing
    torch.manual_seed(1)
    a = agg(content, pos)
    moved = content.clone()
    moved[0, 1] += 5.0
    torch.manual_seed(1)
    b = agg(moved, pos)
    assert torch.allclose(a[0, 0], b[0, 0]) and not torch.allclose(a[0, 1], b[0, 1])


def test_hybrid_point_queries_differ_between_instances_hierarchical_are_shared():
    torch.manual_seed(0)
    for scheme, shared in (('hierarchical', True), ('hybrid', False)):
        gen = QueryGenerator(scheme, Q, P, D)
        queries = gen().view(Q, P, 2 * D)
        point_part = queries - gen.instance_embed.weight[:, None, :]  # (Q, P, 2d)
        same = torch.allclose(point_part[0], point_part[1])
        assert same is shared, scheme
    basic = QueryGenerator('basic', Q, P, D)
    assert basic().shape == (Q * P, 2 * D)


def test_unknown_scheme_and_fusion_are_rejected():
    with pytest.raises(ConfigError, match='scheme'):
        QueryGenerator('fancy', Q, P, D)
    with pytest.raises(ConfigError, match='fusion'):
        QueryFusion('max', P, D, 4, 32, 0.0)
    with pytest.raises(ConfigError, match='aggregation'):
        FeatureAggregation('global', P, D, 4, 0.0, 0.0)


@pytest.mark.parametrize('mode', ['mean', 'ffn', 'attention'])
def test_fusion_mixes_only_within_an_instance(mode):
    torch.manual_seed(0)
    fusion = QueryFusion(mode, P, D, 4, 32, dropout=0.0).eval()
    content, pos = torch.randn(2, Q * P, D), torch.randn(2, Q * P, D)
    out = fusion(pos, content)
    assert out.shape == content.shape
    moved = content.clone()
    moved[:, 2 * P] += 3.0  # first point of instance 2
    diff = (fusion(pos, moved) - out).abs().amax(-1).view(2, Q, P)
    assert torch.all(diff[:, :2] == 0)
    # the other points of instance 2 see the change: the fusion does mix inside the instance
    assert torch.all(diff[:, 2, 1:] > 1e-6)


def test_no_fusion_is_identity():
    content = torch.randn(1, Q * P, D)
    assert QueryFusion('none', P, D, 4, 32, 0.0)(torch.randn_like(content), content) is content
