"""One-to-many losses against repeated ground truth (training/one_to_many.py)."""

import pytest
import torch

from insmapper_ros.errors import ConfigError, InputError
from insmapper_ros.model.outputs import (
    ONE_TO_MANY_LOGITS,
    ONE_TO_MANY_POINTS,
    LayerOutput,
    ModelOutput,
)
from insmapper_ros.training import HungarianMatcher, SetCriterion, Targets
from insmapper_ros.training.one_to_many import (
    OneToManyCriterion,
    one_to_many_output,
    repeat_targets,
)

KEYS = ('loss_cls', 'loss_pts', 'loss_dir')


def _targets(seed, num_gt, num_perm=2, num_pts=6):
    gen = torch.Generator().manual_seed(seed)
    forward = torch.rand(num_gt, num_pts, 2, generator=gen) * 0.8 + 0.1
    points = torch.stack([forward, forward.flip(1)], dim=1)[:, :num_perm]
    valid = torch.ones(num_gt, num_perm, dtype=torch.bool)
    if num_gt:
        valid[0, 1] = False  # one padded ordering must stay padded in every copy
    return Targets(torch.randint(0, 4, (num_gt,), generator=gen), points, valid)


def _output(seed, batch=2, queries=4, extra=12, num_pts=6, layers=3):
    gen = torch.Generator().manual_seed(seed)
    made = [LayerOutput(torch.randn(batch, queries, 4, generator=gen),
                        torch.rand(batch, queries, num_pts, 2, generator=gen))
            for _ in range(layers)]
    extras = {ONE_TO_MANY_LOGITS: torch.randn(layers, batch, extra, 4, generator=gen),
              ONE_TO_MANY_POINTS: torch.rand(layers, batch, extra, num_pts, 2, generator=gen)}
    return ModelOutput(made[-1].pred_logits, made[-1].pred_points, aux_outputs=made[:-1],
                       extras=extras)


def test_repeat_targets_copies_every_instance_k_times():
    t = _targets(0, 3)
    r = repeat_targets(t, 4)
    assert r.num_instances == 12
    for copy in range(4):
        sl = slice(3 * copy, 3 * copy + 3)
        assert torch.equal(r.labels[sl], t.labels)
        assert torch.equal(r.points_norm[sl], t.points_norm)
        assert torch.equal(r.valid[sl], t.valid)
    assert repeat_targets(_targets(0, 0), 3).num_instances == 0
    with pytest.raises(ConfigError, match='groups = 0'):
        repeat_targets(t, 0)


def test_repeated_matching_assigns_every_copy_and_k_queries_per_gt():
    """k*Q queries against k-times repeated GT: every copy is matched, so k positives per GT."""
    k, q, g = 3, 4, 4  # G = Q: the one-to-one set could give each GT only one query
    out = _output(1, batch=2, queries=q, extra=k * q)
    many = one_to_many_output(out)
    targets = [_targets(2, g), _targets(3, 2)]
    repeated = [repeat_targets(t, k) for t in targets]
    matches = HungarianMatcher().match(many.pred_logits, many.pred_points, repeated)
    for (pred_idx, gt_idx, _), t in zip(matches, targets, strict=True):
        assert sorted(gt_idx.tolist()) == list(range(k * t.num_instances))
        assert len(set(pred_idx.tolist())) == k * t.num_instances  # distinct queries
        per_gt = torch.bincount(gt_idx % t.num_instances, minlength=t.num_instances)
        assert per_gt.tolist() == [k] * t.num_instances


def test_one_to_many_output_rebuilds_the_layers():
    out = _output(4, layers=3)
    many = one_to_many_output(out)
    assert len(many.aux_outputs) == 2
    assert torch.equal(many.pred_logits, out.extras[ONE_TO_MANY_LOGITS][-1])
    assert torch.equal(many.aux_outputs[0].pred_points, out.extras[ONE_TO_MANY_POINTS][0])
    assert one_to_many_output(ModelOutput(out.pred_logits, out.pred_points)) is None
    half = ModelOutput(out.pred_logits, out.pred_points,
                       extras={ONE_TO_MANY_LOGITS: out.extras[ONE_TO_MANY_LOGITS]})
    with pytest.raises(InputError, match='one-to-many extras'):
        one_to_many_output(half)


@pytest.mark.parametrize('weight', [1.0, 0.25])
def test_losses_are_weight_times_set_criterion_on_repeated_gt(weight):
    out = _output(5)
    targets = [_targets(6, 3), _targets(7, 0)]
    criterion = SetCriterion()
    losses = OneToManyCriterion(criterion, 3, weight)(out, targets)
    reference = criterion(one_to_many_output(out), [repeat_targets(t, 3) for t in targets])
    assert set(losses) == {f'o2m.{k}' for k in reference}
    assert {f'o2m.d{i}.{k}' for i in (0, 1) for k in KEYS} <= set(losses)
    for key, value in reference.items():
        torch.testing.assert_close(losses[f'o2m.{key}'], weight * value)
    parts = sum(v for k, v in losses.items() if k != 'o2m.loss')
    torch.testing.assert_close(losses['o2m.loss'], parts)
    # repeated GT differs from plain GT: the positives and the matching change
    plain = criterion(one_to_many_output(out), targets)
    assert not torch.allclose(plain['loss'], reference['loss'])


def test_bad_arguments_and_missing_predictions():
    with pytest.raises(ConfigError, match='groups = 0'):
        OneToManyCriterion(SetCriterion(), 0, 1.0)
    with pytest.raises(ConfigError, match='weight = 0.0'):
        OneToManyCriterion(SetCriterion(), 2, 0.0)
    out = _output(8)
    bare = ModelOutput(out.pred_logits, out.pred_points, out.aux_outputs)
    with pytest.raises(InputError, match='no one-to-many predictions'):
        OneToManyCriterion(SetCriterion(), 2, 1.0)(bare, [_targets(0, 1), _targets(1, 1)])
