import pytest
import torch
import torch.nn.functional as F

from insmapper_ros.errors import ConfigError
from insmapper_ros.model.outputs import LayerOutput, ModelOutput
from insmapper_ros.training import LossWeights, SetCriterion, Targets, sigmoid_focal_loss

KEYS = ('loss_cls', 'loss_pts', 'loss_dir')


def _targets(seed, num_gt, num_perm=2, num_pts=6):
    gen = torch.Generator().manual_seed(seed)
    forward = torch.rand(num_gt, num_pts, 2, generator=gen) * 0.8 + 0.1
    points = torch.stack([forward, forward.flip(1)], dim=1)[:, :num_perm]
    return Targets(torch.randint(0, 4, (num_gt,), generator=gen), points,
                   torch.ones(num_gt, num_perm, dtype=torch.bool))


def _output(seed, batch=2, queries=5, num_pts=6, layers=3):
    gen = torch.Generator().manual_seed(seed)
    made = [LayerOutput(torch.randn(batch, queries, 4, generator=gen),
                        torch.rand(batch, queries, num_pts, 2, generator=gen))
            for _ in range(layers)]
    return ModelOutput(made[-1].pred_logits, made[-1].pred_points, aux_outputs=made[:-1])


def test_all_layers_have_finite_named_losses_and_a_total():
    losses = SetCriterion()(_output(0), [_targets(1, 3), _targets(2, 1)])
    expected = set(KEYS) | {f'd{i}.{k}' for i in (0, 1) for k in KEYS} | {'loss'}
    assert set(losses) == expected
    assert all(torch.isfinite(v) and v.dim() == 0 for v in losses.values())
    parts = sum(v for k, v in losses.items() if k != 'loss')
    torch.testing.assert_close(losses['loss'], parts)


def test_perfect_predictions_give_zero_regression_losses():
    targets = [_targets(3, 2), _targets(4, 3)]
    logits = torch.full((2, 5, 4), -12.0)
    points = torch.rand(2, 5, 6, 2)
    for b, t in enumerate(targets):
        for g in range(t.num_instances):
            logits[b, g, t.labels[g]] = 12.0
            points[b, g] = t.points_norm[g, 1]  # the reversed ordering: must be matched
    losses = SetCriterion()(ModelOutput(logits, points), targets)
    assert float(losses['loss_pts']) < 1e-6
    assert float(losses['loss_dir']) < 1e-6
    assert float(losses['loss_cls']) < 1e-4


def test_hand_computed_single_pair():
    target = Targets(torch.tensor([2]), torch.tensor([[[[0.5, 0.5], [0.6, 0.5], [0.7, 0.5]]]]),
                     torch.ones(1, 1, dtype=torch.bool))
    pred = torch.tensor([[[[0.5, 0.5], [0.6, 0.6], [0.7, 0.5]]]])  # middle point off by 0.1
    logits = torch.tensor([[[0.0, 0.0, 1.0, 0.0]]])
    losses = SetCriterion()(ModelOutput(logits, pred), [target])
    assert float(losses['loss_pts']) == pytest.approx(5.0 * 0.1, rel=1e-5)
    # In metres the two target directions are (6, 0); the predicted ones (6, 3) and (6, -3).
    cos = 6 / (36 + 9) ** 0.5
    assert float(losses['loss_dir']) == pytest.approx(0.005 * 2 * (1 - cos), rel=1e-5)
    cls_target = torch.tensor([[[0.0, 0.0, 1.0, 0.0]]])
    want = 2.0 * sigmoid_focal_loss(logits, cls_target).sum()
    torch.testing.assert_close(losses['loss_cls'], want)


def test_focal_loss_matches_its_definition():
    logits, target = torch.tensor([1.5, -0.5]), torch.tensor([1.0, 0.0])
    p = torch.sigmoid(logits)
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction='none')
    want = bce * torch.tensor([0.25 * (1 - p[0]) ** 2, 0.75 * p[1] ** 2])
    torch.testing.assert_close(sigmoid_focal_loss(logits, target), want)


def test_empty_targets_give_only_a_classification_loss():
    losses = SetCriterion()(_output(5, layers=1), [_targets(6, 0), _targets(7, 0)])
    assert float(losses['loss_pts']) == 0.0 and float(losses['loss_dir']) == 0.0
    assert float(losses['loss_cls']) > 0.0


def test_optimising_free_predictions_lowers_every_loss():
    torch.manual_seed(0)
    targets = [_targets(8, 3)]
    logit_param = torch.zeros(1, 6, 4, requires_grad=True)
    point_param = torch.randn(1, 6, 6, 2, requires_grad=True)
    criterion = SetCriterion()
    optimiser = torch.optim.Adam([logit_param, point_param], lr=0.05)

    def run():
        out = ModelOutput(logit_param, point_param.sigmoid(),
                          aux_outputs=[LayerOutput(logit_param * 0.5, point_param.sigmoid())])
        return criterion(out, targets)

    first = {k: float(v.detach()) for k, v in run().items()}
    for _ in range(60):
        optimiser.zero_grad()
        run()['loss'].backward()
        optimiser.step()
    last = {k: float(v.detach()) for k, v in run().items()}
    assert last['loss'] < 0.3 * first['loss']
    for key in KEYS:
        assert last[key] < first[key], key


def test_zero_weights_are_rejected():
    with pytest.raises(ConfigError, match='dir = 0'):
        LossWeights(dir=0.0)


@pytest.mark.slow  # builds a ResNet-18 model: several seconds on 2 shared cores
def test_criterion_trains_through_a_tiny_model():
    from insmapper_ros.model import build_model
    from insmapper_ros.model.config import (
        BackboneConfig,
        DecoderConfig,
        InputConfig,
        ModelConfig,
        QueryConfig,
        ViewTransformConfig,
    )

    torch.manual_seed(0)
    config = ModelConfig(
        preset='tiny_test', embed_dims=32, ffn_dims=64,
        input=InputConfig(num_cameras=2, height=64, width=96),
        backbone=BackboneConfig(depth=18),
        view_transform=ViewTransformConfig(bev_x=8, bev_y=4, self_attn_heads=4),
        queries=QueryConfig(num_instances=3, num_points=6, fusion_ffn_hidden=32),
        decoder=DecoderConfig(num_layers=2, num_heads=4))
    model = build_model(config)
    projections = torch.eye(4).expand(1, 2, 4, 4).clone()
    projections[..., 0, 3] = 48.0  # some points land inside the 96 x 64 image
    outputs = model(torch.randn(1, 2, 3, 64, 96), projections)
    losses = SetCriterion()(outputs, [_targets(9, 2)])
    assert {'loss_cls', 'd0.loss_cls', 'loss'} <= set(losses)
    losses['loss'].backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
