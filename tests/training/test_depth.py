"""The depth-supervision aid: targets aligned with the input, loss, head, checkpoints, config."""

import numpy as np
import pytest
import torch
from training_helpers import TINY_HEIGHT, TINY_WIDTH, tiny_model_config, tiny_train_config

from insmapper_ros.bags import BagWriter
from insmapper_ros.bags.layout import SceneBagWriter
from insmapper_ros.data.builtin_rigs import nuscenes_rig
from insmapper_ros.data.ground_truth import GroundTruthBuilder
from insmapper_ros.errors import ConfigError, DataError, InputError
from insmapper_ros.model.checkpoint import load_model
from insmapper_ros.model.config import PRESETS, AuxConfig, config_from_dict, config_to_dict
from insmapper_ros.model.heads import DEPTH_BINS_M, DepthHead, num_depth_bins
from insmapper_ros.model.insmapper import build_model
from insmapper_ros.model.mapper import MapPredictor
from insmapper_ros.model.outputs import DEPTH
from insmapper_ros.render.renderer import Renderer
from insmapper_ros.training.config import load_train_config
from insmapper_ros.training.dataset import BagDataset
from insmapper_ros.training.depth import depth_labels, depth_loss
from insmapper_ros.training.trainer import Trainer
from insmapper_ros.worlds.procedural import generate_world
from msg_conversions.image import encode_rgb

pytestmark = pytest.mark.usefixtures('one_thread')

DEPTH_AUX = AuxConfig(depth_weight=3.0)


@pytest.fixture(scope='module')
def depth_bag(tmp_path_factory):
    """The tiny procedural world of the ``bag`` fixture (seed 3, three poses), with depth."""
    from insmapper_ros.convert.make_worlds import main as make_worlds

    root = tmp_path_factory.mktemp('depth_worlds')
    assert make_worlds(['--seeds', '3', '--poses', '3', '--out', str(root), '--width',
                        str(TINY_WIDTH), '--height', str(TINY_HEIGHT), '--depth', '--quiet']) == 0
    return next(p.parent for p in root.glob('*/metadata.yaml'))


def _flat_bag(path, width, height, block):
    """One pose of world 3 without obstacles (only the flat ground z = 0 has depth)."""
    world = generate_world(3, nuscenes_rig(width, height), num_poses=1)
    renderer = Renderer(world.rig, obstacles=False)
    pose = world.poses[0]
    with BagWriter(path, atomic=True) as writer:
        layout = SceneBagWriter(writer, world.rig.camera_names, ground_truth=True, depth=True)
        layout.static_tf(world.rig, pose.stamp_ns)
        layout.pose(pose.stamp_ns, pose.map_from_base)
        layout.ground_truth(pose.stamp_ns, GroundTruthBuilder(world.vector_map).build(
            pose.map_from_base, n_points=None))
        images, depths = renderer.render_world_frame_with_depth(world, 0, 3)
        for camera, rgb, depth in zip(world.rig.cameras, images, depths, strict=True):
            layout.camera_info(camera, pose.stamp_ns)
            layout.image(camera.name, pose.stamp_ns, encode_rgb(rgb, 'jpeg'))
            layout.depth(camera.name, pose.stamp_ns, depth, block)
    return path


def _ground_depth(projection, u, v):
    """Optical depth of the ground point (base_link z = 0) seen at input pixel (u, v)."""
    p = np.asarray(projection, dtype=np.float64)
    # P [x, y, 0, 1] = [u z, v z, z]: three linear equations in x, y, z
    a = np.array([[p[0, 0], p[0, 1], -u], [p[1, 0], p[1, 1], -v], [p[2, 0], p[2, 1], -1.0]])
    z = np.linalg.solve(a, -p[:3, 3])[2]
    return z if z > 0 else np.inf


def test_the_depth_of_a_cell_is_the_ground_it_covers_after_the_letterbox(tmp_path):
    # 320 x 198 into small_lite's 320 x 176 input: scale 0.889 -> 284 x 176, columns 284-319
    # padding; stride 16: 11 x 20 cells; blocks of 4 image pixels are 3.6 input pixels.
    bag = _flat_bag(tmp_path / 'flat', 320, 198, block=4)
    config = PRESETS['small_lite'].replace(aux=DEPTH_AUX)
    sample = BagDataset([bag], config).sample(0)
    assert sample.depth.shape == (6, 11, 20) and sample.depth.dtype == torch.float32
    stride, scale = 16, 176 / 198
    margin = 4 * scale  # a block: how far a cell's blocks may reach past its edges
    checked = 0
    for cam in range(6):
        projection = sample.projections[cam].numpy()
        for r in range(11):
            for c in range(18):
                outer = [_ground_depth(projection, u, v)
                         for u in (c * stride - margin, (c + 1) * stride + margin)
                         for v in (r * stride - margin, (r + 1) * stride + margin)]
                inner = [_ground_depth(projection, u, v)
                         for u in (c * stride + margin, (c + 1) * stride - margin)
                         for v in (r * stride + margin, (r + 1) * stride - margin)]
                if max(outer) > 30.0:  # near the horizon or the haze: not sure to be drawn
                    continue
                target = float(sample.depth[cam, r, c])
                # the nearest ground within the cell's blocks: between the nearest point of
                # the cell widened by a block and that of the cell narrowed by one
                assert min(outer) * (1 - 1e-3) - 1e-3 <= target, (cam, r, c)
                assert target <= min(inner) * (1 + 1e-3) + 1e-3, (cam, r, c)
                checked += 1
    assert checked > 100
    # The padding columns (input u >= 288) have no depth; the last image column does.
    assert not sample.depth[:, :, 18:].any()
    assert (sample.depth[:, -3:, 17] > 0).all()


def test_depth_bins_are_maptrv2s_and_out_of_range_depth_is_invalid():
    first, end, width = DEPTH_BINS_M
    assert (first, end, width) == (1.0, 35.0, 0.5) and num_depth_bins() == 68
    depths = torch.tensor([0.0, 0.99, 1.0, 1.49, 1.5, 20.25, 34.99, 35.0, 60.0])
    assert depth_labels(depths).tolist() == [-1, -1, 0, 0, 1, 38, 67, -1, -1]


def test_the_loss_is_the_cross_entropy_of_the_valid_cells_with_no_gradient_elsewhere():
    torch.manual_seed(0)
    logits = torch.randn(1, 2, num_depth_bins(), 3, 4, requires_grad=True)
    depth = torch.rand(1, 2, 3, 4) * 30.0 + 2.0
    depth[0, 0, 0] = 0.0  # no surface
    depth[0, 1, :, 1] = 50.0  # beyond the bins
    loss = depth_loss(logits, depth, 3.0)
    labels = depth_labels(depth)
    valid = labels >= 0
    log_p = torch.log_softmax(logits.detach(), dim=2)
    expected = -3.0 * torch.stack([log_p[0, n, labels[0, n, r, c], r, c]
                                   for n, r, c in zip(*torch.nonzero(valid[0]).T,
                                                      strict=True)]).mean()
    assert float(loss.detach()) == pytest.approx(float(expected), rel=1e-5)
    loss.backward()
    grad = logits.grad.abs().sum(dim=2)  # (1, 2, 3, 4)
    assert torch.all(grad[~valid] == 0) and torch.all(grad[valid] > 0)
    zero = depth_loss(torch.zeros(1, 2, num_depth_bins(), 3, 4), torch.zeros(1, 2, 3, 4), 3.0)
    assert float(zero) == 0.0  # nothing to supervise
    with pytest.raises(InputError, match=r'\(1, 2, 68, 3, 4\)'):
        depth_loss(logits, torch.zeros(1, 2, 4, 3), 3.0)


def test_the_head_fits_a_batch_of_depths():
    torch.manual_seed(0)
    features = torch.randn(1, 2, 8, 4, 5)
    depth = torch.rand(1, 2, 4, 5) * 30.0 + 2.0
    head = DepthHead(8, num_depth_bins())
    optimizer = torch.optim.Adam(head.parameters(), lr=1e-2)
    losses = []
    for _ in range(60):
        loss = depth_loss(head(features), depth, 1.0)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert losses[0] == pytest.approx(np.log(num_depth_bins()), rel=0.1)  # uniform at first
    assert losses[-1] < 0.25 * losses[0]


def test_the_aid_is_off_by_default_and_in_every_preset_and_recipe():
    assert AuxConfig().depth_weight == 0.0
    assert all(config.aux.depth_weight == 0.0 for config in PRESETS.values())
    for recipe in ('small', 'small_lite', 'small_o2m', 'paper_r50'):
        model_config, _ = load_train_config(f'insmapper_ros/config/train_{recipe}.yaml')
        assert model_config.aux.depth_weight == 0.0
    assert build_model(tiny_model_config()).depth_head is None


@pytest.mark.parametrize('bad', [-1.0, float('nan'), float('inf')])
def test_a_bad_weight_is_refused_naming_it(bad):
    with pytest.raises(ConfigError, match=f'aux.depth_weight = {bad!r}'):
        AuxConfig(depth_weight=bad)
    data = config_to_dict(tiny_model_config())
    data['aux']['depth_weight'] = 'three'
    with pytest.raises(ConfigError, match="aux.depth_weight must be float, got 'three'"):
        config_from_dict(data)


def test_the_head_runs_in_training_only_and_changes_no_other_output():
    config = tiny_model_config()
    torch.manual_seed(0)
    plain = build_model(config)
    torch.manual_seed(0)
    aided = build_model(config.replace(aux=DEPTH_AUX))
    extra = set(aided.state_dict()) - set(plain.state_dict())
    assert extra and all(k.startswith('depth_head.') for k in extra)
    assert all(torch.equal(v, aided.state_dict()[k]) for k, v in plain.state_dict().items())
    images, projections = torch.randn(1, 6, 3, 48, 80), torch.randn(1, 6, 4, 4)
    outputs = []
    for model in (plain, aided):
        torch.manual_seed(1)  # the same dropout draws
        outputs.append(model.train()(images, projections))
    assert DEPTH not in outputs[0].extras
    assert outputs[1].extras[DEPTH].shape == (1, 6, 68, 2, 3)  # stride 32: 48 x 80 -> 2 x 3
    assert torch.equal(outputs[0].pred_points, outputs[1].pred_points)
    depth_loss(outputs[1].extras[DEPTH], torch.full((1, 6, 2, 3), 10.0), 3.0).backward()
    grads = {name: p.grad for name, p in aided.named_parameters()}
    for prefix in ('depth_head.', 'neck.', 'backbone.'):
        assert any(g is not None and g.abs().sum() > 0
                   for k, g in grads.items() if k.startswith(prefix)), prefix
    with torch.no_grad():
        assert DEPTH not in aided.eval()(images, projections).extras


def test_with_both_camera_aids_the_depth_and_pv_heads_start_from_different_weights():
    config = tiny_model_config()
    aux = AuxConfig(depth_weight=3.0, pv_seg_weight=1.0)
    torch.manual_seed(0)
    both = build_model(config.replace(aux=aux))
    torch.manual_seed(0)
    pv_only = build_model(config.replace(aux=AuxConfig(pv_seg_weight=1.0)))
    depth_conv = both.depth_head.layers[0].weight
    pv_conv = both.pv_seg_head.layers[0].weight
    assert depth_conv.shape == pv_conv.shape and not torch.equal(depth_conv, pv_conv)
    # the PV head's own draw is what it was before the depth head existed
    assert torch.equal(pv_conv, pv_only.pv_seg_head.layers[0].weight)


def test_the_dataset_reads_and_caches_the_depth_only_when_asked(tmp_path, depth_bag, bag):
    config = tiny_model_config().replace(aux=DEPTH_AUX)
    first = BagDataset([depth_bag], config, tmp_path / 'cache')
    assert len(first) == 3 and first.decoded_depth_images == 0  # read at the first sample
    samples = [first.sample(i).depth for i in range(3)]
    assert samples[0].shape == (6, 2, 3)  # 160 x 90 -> 80 x 45 in 80 x 48, stride 32
    assert all((s > 0).any() for s in samples)
    assert not torch.equal(samples[0], samples[2])  # the ego moves
    again = BagDataset([depth_bag], config, tmp_path / 'cache')
    assert first.decoded_depth_images == 18  # 3 frames x 6 cameras
    assert all(torch.equal(again.sample(i).depth, s) for i, s in enumerate(samples))
    assert again.decoded_images == 0 and again.decoded_depth_images == 0
    assert BagDataset([depth_bag], tiny_model_config()).sample(0).depth is None
    plain = BagDataset([bag], config)  # a bag without depth images: frames (validation) fine
    assert plain.frame(0).images
    with pytest.raises(DataError, match='make-worlds --depth'):
        plain.sample(0)  # a training sample needs them


def test_the_loss_joins_the_total_and_a_checkpoint_with_the_head_predicts_as_without(
        tmp_path, depth_bag):
    plain_config = tiny_model_config()
    aided_config = plain_config.replace(aux=DEPTH_AUX)
    train = tiny_train_config(max_steps=2, checkpoint_every=100)
    aided = Trainer(aided_config, train, BagDataset([depth_bag], aided_config), tmp_path / 'a',
                    show_progress=False)
    result = aided.train()
    assert 0 < result.losses['loss_depth'] < result.losses['loss']
    parts = sum(v for k, v in result.losses.items() if k != 'loss')
    assert result.losses['loss'] == pytest.approx(parts, rel=1e-5)
    checkpoint = tmp_path / 'a' / 'checkpoints' / 'step_0000002.safetensors'
    assert any(k.startswith('depth_head.') for k in load_model(checkpoint).state_dict())

    plain = Trainer(plain_config, train, BagDataset([depth_bag], plain_config), tmp_path / 'b',
                    show_progress=False)
    report = plain.init_weights(checkpoint)  # the head's tensors are dropped
    assert not any(k.startswith('depth_head.') for k in plain.model.state_dict())
    assert not report.fresh
    without = plain.save()

    frame = BagDataset([depth_bag], plain_config).frame(1)
    images = [np.asarray(im) for im in frame.images]
    raw = [MapPredictor.from_checkpoint(path, device='cpu').predict_raw(
        images, frame.intrinsics, frame.base_from_optical) for path in (checkpoint, without)]
    assert DEPTH not in raw[0].extras
    assert torch.equal(raw[0].pred_logits, raw[1].pred_logits)
    assert torch.equal(raw[0].pred_points, raw[1].pred_points)
