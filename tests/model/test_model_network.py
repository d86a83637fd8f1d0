import pytest
import torch
from model_helpers import random_images, ring_rig, tiny_config

from insmapper_ros.errors import ConfigError, InputError
from insmapper_ros.model.config import AuxConfig, preset
from insmapper_ros.model.insmapper import build_model
from insmapper_ros.model.preprocess import preprocess_frame


def _inputs(config, seed=0):
    cams = config.input.num_cameras
    ks, ts = ring_rig(cams)
    images, projections = preprocess_frame(random_images(cams, seed=seed), ks, ts, config.input)
    return images[None], projections[None]


@pytest.mark.parametrize('num_cameras', [6, 7])
def test_output_shapes(num_cameras):
    torch.manual_seed(0)
    config = tiny_config(num_cameras)
    model = build_model(config).eval()
    images, projections = _inputs(config)
    images = images.expand(2, -1, -1, -1, -1)
    projections = projections.expand(2, -1, -1, -1)
    with torch.no_grad():
        out = model(images, projections)
    q, p, k = config.queries.num_instances, config.queries.num_points, config.num_classes
    assert out.pred_logits.shape == (2, q, k)
    assert out.pred_points.shape == (2, q, p, 2)
    assert len(out.aux_outputs) == config.decoder.num_layers - 1
    for aux in out.aux_outputs:
        assert aux.pred_logits.shape == (2, q, k) and aux.pred_points.shape == (2, q, p, 2)
    assert ((out.pred_points >= 0) & (out.pred_points <= 1)).all()
    assert out.extras == {}


def test_wrong_camera_count_is_refused():
    model = build_model(tiny_config(6)).eval()
    images, projections = _inputs(tiny_config(7))
    with pytest.raises(InputError, match='7 cameras'):
        model(images, projections)


def test_eval_is_deterministic_and_training_uses_dropout():
    torch.manual_seed(0)
    config = tiny_config()
    model = build_model(config).eval()
    images, projections = _inputs(config)
    with torch.no_grad():
        a, b = model(images, projections), model(images, projections)
        torch.testing.assert_close(a.pred_logits, b.pred_logits, rtol=0, atol=0)
        torch.testing.assert_close(a.pred_points, b.pred_points, rtol=0, atol=0)
        model.train()
        c = model(images, projections)
    assert not torch.allclose(a.pred_points, c.pred_points)


def test_images_change_the_output():
    torch.manual_seed(0)
    config = tiny_config()
    model = build_model(config).eval()
    with torch.no_grad():
        a = model(*_inputs(config, seed=0))
        b = model(*_inputs(config, seed=1))
    assert not torch.allclose(a.pred_points, b.pred_points)


def test_train_mode_keeps_backbone_batchnorm_frozen_and_gradients_flow():
    torch.manual_seed(0)
    config = tiny_config()
    model = build_model(config).train()
    bns = [m for m in model.backbone.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert bns and not any(m.training for m in bns)
    assert model.decoder.training and model.view_transform.training
    assert not model.backbone.conv1.weight.requires_grad
    assert not any(p.requires_grad for p in model.backbone.layer1.parameters())
    assert model.backbone.layer2[0].conv1.weight.requires_grad
    running = bns[-1].running_mean.clone()
    out = model(*_inputs(config))
    loss = out.pred_points.sum() + out.pred_logits.sum()
    loss = loss + sum(a.pred_points.sum() for a in out.aux_outputs)
    loss.backward()
    torch.testing.assert_close(bns[-1].running_mean, running)
    assert model.backbone.layer4[0].conv1.weight.grad is not None
    assert model.view_transform.bev_queries.weight.grad is not None
    gkt_grad = model.view_transform.layers[0].cross_attn.value_proj.weight.grad
    assert gkt_grad is not None and gkt_grad.abs().sum() > 0  # images reach the loss via GKT
    assert model.queries.point_embed.weight.grad is not None


@pytest.mark.parametrize('switches', [
    {'scheme': 'basic'}, {'scheme': 'hierarchical'}, {'fusion': 'none'}, {'fusion': 'mean'},
    {'fusion': 'ffn'}, {'aggregation': 'off'}, {'aggregation': 'vanilla'},
    {'blocking_epsilon': 0.0}, {'aggregation_position': 'before_cross'},
])
def test_every_ablation_switch_builds_and_runs(switches):
    torch.manual_seed(0)
    config = tiny_config(**switches)
    model = build_model(config).train()
    out = model(*_inputs(config))
    assert torch.isfinite(out.pred_points).all() and torch.isfinite(out.pred_logits).all()


def test_ablation_switches_change_the_architecture():
    off = set(build_model(tiny_config(aggregation='off')).state_dict())
    inner = set(build_model(tiny_config(aggregation='inner')).state_dict())
    assert not any('aggregation' in n for n in off)
    assert any('aggregation' in n for n in inner)


def test_unknown_switch_values_are_config_errors():
    with pytest.raises(ConfigError, match="'sideways'"):
        tiny_config(aggregation_position='sideways')
    with pytest.raises(ConfigError, match='queries.scheme'):
        tiny_config(scheme='grid')


def test_bev_segmentation_head_is_optional():
    torch.manual_seed(0)
    config = tiny_config().replace(aux=AuxConfig(bev_seg_classes=3))
    model = build_model(config).eval()
    with torch.no_grad():
        out = model(*_inputs(config))
    vt = config.view_transform
    assert out.extras['bev_seg'].shape == (1, 3, vt.bev_x, vt.bev_y)
    with pytest.raises(ConfigError, match='one_to_many_groups = -1'):
        AuxConfig(one_to_many_groups=-1)


def test_a_camera_that_sees_the_bev_changes_it():
    """GKT uses the geometry: blanking the camera that sees the front changes front cells."""
    torch.manual_seed(0)
    config = tiny_config()
    model = build_model(config).eval()
    images, projections = _inputs(config)
    features = model.neck(model.backbone(images.flatten(0, 1)))[None]
    with torch.no_grad():
        bev_a = model.view_transform(features, projections, images.shape[-2:])
        features_b = features.clone()
        features_b[:, 0] = torch.randn_like(features_b[:, 0])  # camera 0 looks along +x
        bev_b = model.view_transform(features_b, projections, images.shape[-2:])
    diff = (bev_a - bev_b).abs().amax(1)[0]  # (Y, X)
    x_cells = config.view_transform.bev_x
    assert diff[:, -1].max() > 1e-4  # front edge, seen by camera 0
    # back edge: only the rear cameras see it, and one encoder layer mixes no cells after GKT
    assert diff[:, 0].max().item() == 0.0
    assert diff[:, x_cells // 2:].max() > diff[:, 0].max()


def test_paper_preset_builds_with_the_paper_sizes():
    config = preset('paper_r50')
    model = build_model(config)
    assert model.backbone.out_channels == 2048
    assert model.view_transform.bev_queries.weight.shape == (200 * 100, 256)
    assert len(model.decoder.layers) == 6
    assert model.queries.point_embed.weight.shape == (50 * 20, 512)
    assert model.queries.instance_embed.weight.shape == (50, 512)


def test_model_output_map_reaches_every_tensor():
    from insmapper_ros.model.outputs import LayerOutput, ModelOutput

    half = torch.zeros(1, 2, 3, dtype=torch.bfloat16)
    out = ModelOutput(half, half[..., None], [LayerOutput(half, half)], {'bev_seg': half})
    floated = out.map(lambda t: t.float() + 1)
    tensors = [floated.pred_logits, floated.pred_points, floated.aux_outputs[0].pred_logits,
               floated.aux_outputs[0].pred_points, floated.extras['bev_seg']]
    assert all(t.dtype == torch.float32 and bool((t == 1).all()) for t in tensors)
    assert floated.pred_points.shape == (1, 2, 3, 1) and out.pred_logits.dtype == torch.bfloat16
