"""The perspective-view segmentation aid: targets, head, loss, checkpoints, config."""

import numpy as np
import pytest
import torch
from training_helpers import tiny_model_config, tiny_train_config

from insmapper_ros.errors import ConfigError, InputError
from insmapper_ros.map_element import Category, MapElement
from insmapper_ros.model.checkpoint import load_model
from insmapper_ros.model.config import AuxConfig, config_from_dict, config_to_dict
from insmapper_ros.model.insmapper import build_model
from insmapper_ros.model.outputs import PV_SEG
from insmapper_ros.model.preprocess import projection_matrices
from insmapper_ros.training.dataset import BagDataset
from insmapper_ros.training.pv_seg import pv_seg_loss, rasterise_pv
from insmapper_ros.training.trainer import Trainer

pytestmark = pytest.mark.usefixtures('one_thread')

# A 320 x 176 input at stride 16 (small_lite): 11 x 20 cells. The principal point sits in the
# middle of cell column 10 (u = 168 = 10.5 * 16); fx = fy = 100 px; cameras 1.5 m above ground.
INPUT_HW, STRIDE = (176, 320), 16
K = np.array([[100.0, 0.0, 168.0], [0.0, 100.0, 88.0], [0.0, 0.0, 1.0]])


def _camera(forward: float) -> np.ndarray:
    """base_link <- optical of a camera 1.5 m up looking along base x (+1) or -x (-1)."""
    base_from_optical = np.eye(4)
    # columns: optical x (right), y (down), z (forward) in base_link
    base_from_optical[:3, :3] = [[0.0, 0.0, forward], [-forward, 0.0, 0.0], [0.0, -1.0, 0.0]]
    base_from_optical[2, 3] = 1.5
    return base_from_optical


PROJECTIONS = projection_matrices(np.stack([K, K]), np.stack([_camera(1.0), _camera(-1.0)]))


def _line(x0, x1, category=Category.DIVIDER):
    return MapElement(int(category), np.array([[x0, 0.0], [x1, 0.0]]))


def _cells(mask):
    return {(int(r), int(c)) for r, c in zip(*np.nonzero(mask), strict=True)}


def test_a_line_ahead_lands_on_the_cells_it_projects_to():
    masks = rasterise_pv([_line(5.0, 30.0)], PROJECTIONS, INPUT_HW, STRIDE)
    assert masks.shape == (2, 1, 11, 20) and masks.dtype == np.float32
    # u = 168 for every point (y = 0): column 10; v = 88 + 100 * 1.5 / x runs from 118 (x 5,
    # row 7) to 93 (x 30, row 5).
    assert _cells(masks[0, 0]) == {(5, 10), (6, 10), (7, 10)}
    assert not masks[1].any()  # the rear camera does not see it


def test_segments_behind_a_camera_are_dropped_or_cut_at_the_near_plane():
    behind = rasterise_pv([_line(-30.0, -5.0)], PROJECTIONS, INPUT_HW, STRIDE)
    assert not behind[0].any()
    assert _cells(behind[1, 0]) == {(5, 10), (6, 10), (7, 10)}  # mirrored for the rear camera
    # From 10 m behind to 10 m ahead: the front camera sees x in (0.1, 10], which runs from far
    # below the image up to v = 103 (row 6). Dividing the rear point by its negative depth
    # instead would put it at v = 73 (row 4), above the line's true end.
    across = rasterise_pv([_line(-10.0, 10.0)], PROJECTIONS, INPUT_HW, STRIDE)
    assert _cells(across[0, 0]) == {(row, 10) for row in range(6, 11)}
    assert _cells(across[1, 0]) == {(row, 10) for row in range(6, 11)}


def test_the_three_painted_classes_are_drawn_and_centerlines_are_not():
    for category in (Category.DIVIDER, Category.PED_CROSSING, Category.BOUNDARY):
        assert rasterise_pv([_line(5.0, 30.0, category)], PROJECTIONS, INPUT_HW, STRIDE).any()
    centre = rasterise_pv([_line(5.0, 30.0, Category.CENTERLINE)], PROJECTIONS, INPUT_HW, STRIDE)
    assert not centre.any()


def test_the_loss_refuses_masks_of_another_grid():
    logits = torch.zeros(1, 2, 1, 11, 20)
    assert pv_seg_loss(logits, torch.zeros(1, 2, 1, 11, 20), 2.0) == pytest.approx(
        2.0 * np.log(2.0))
    with pytest.raises(InputError, match=r'\(1, 2, 1, 6, 10\)'):
        pv_seg_loss(logits, torch.zeros(1, 2, 1, 6, 10), 2.0)


@pytest.mark.parametrize('bad', [-1.0, float('nan'), float('inf')])
def test_a_bad_weight_is_refused_naming_it(bad):
    with pytest.raises(ConfigError, match=f'aux.pv_seg_weight = {bad!r}'):
        AuxConfig(pv_seg_weight=bad)
    data = config_to_dict(tiny_model_config())
    data['aux']['pv_seg_weight'] = 'two'
    with pytest.raises(ConfigError, match="aux.pv_seg_weight must be float, got 'two'"):
        config_from_dict(data)


def _pair():
    """The tiny model without and with the aid, from the same seed."""
    config = tiny_model_config()
    torch.manual_seed(0)
    plain = build_model(config)
    torch.manual_seed(0)
    aided = build_model(config.replace(aux=AuxConfig(pv_seg_weight=2.0)))
    return plain, aided


def test_the_head_runs_in_training_only_and_changes_no_other_output():
    plain, aided = _pair()
    assert plain.pv_seg_head is None
    own = plain.state_dict()
    extra = set(aided.state_dict()) - set(own)
    assert extra and all(k.startswith('pv_seg_head.') for k in extra)
    assert all(torch.equal(v, aided.state_dict()[k]) for k, v in own.items())
    images, projections = torch.randn(1, 6, 3, 48, 80), torch.randn(1, 6, 4, 4)
    outputs = []
    for model in (plain, aided):
        torch.manual_seed(1)  # the same dropout draws
        outputs.append(model.train()(images, projections))
    assert PV_SEG not in outputs[0].extras
    assert outputs[1].extras[PV_SEG].shape == (1, 6, 1, 2, 3)  # stride 32: 48 x 80 -> 2 x 3
    assert torch.equal(outputs[0].pred_points, outputs[1].pred_points)
    with torch.no_grad():
        assert PV_SEG not in aided.eval()(images, projections).extras


def test_the_loss_reaches_the_image_pathway_only():
    _, aided = _pair()
    output = aided.train()(torch.randn(1, 6, 3, 48, 80), torch.randn(1, 6, 4, 4))
    masks = (torch.rand(output.extras[PV_SEG].shape) > 0.8).float()
    pv_seg_loss(output.extras[PV_SEG], masks, 2.0).backward()
    grads = {name: p.grad for name, p in aided.named_parameters()}
    for prefix in ('pv_seg_head.', 'neck.', 'backbone.'):
        assert any(g is not None and g.abs().sum() > 0
                   for k, g in grads.items() if k.startswith(prefix)), prefix
    assert all(g is None for k, g in grads.items()
               if k.startswith(('view_transform.', 'decoder.', 'cls_heads.', 'queries.')))


def test_the_sample_mask_fits_the_head_and_the_loss_joins_the_total(tmp_path, bag):
    config = tiny_model_config().replace(aux=AuxConfig(pv_seg_weight=2.0))
    data = BagDataset([bag], config)
    sample = data.sample(0)
    assert sample.pv_mask.shape == (6, 1, 2, 3)
    assert 0 < sample.pv_mask.sum() < sample.pv_mask.numel()
    assert BagDataset([bag], tiny_model_config()).sample(0).pv_mask is None
    trainer = Trainer(config, tiny_train_config(max_steps=2), data, tmp_path / 'r',
                      show_progress=False)
    result = trainer.train()
    assert 0 < result.losses['loss_pv_seg'] < result.losses['loss']
    parts = sum(v for k, v in result.losses.items() if k != 'loss')
    assert result.losses['loss'] == pytest.approx(parts, rel=1e-5)


def test_a_checkpoint_with_the_aid_loads_into_a_model_without_it_and_back(tmp_path, bag):
    plain_config = tiny_model_config()
    aided_config = plain_config.replace(aux=AuxConfig(pv_seg_weight=2.0))
    train = tiny_train_config(max_steps=1, checkpoint_every=100)
    aided = Trainer(aided_config, train, BagDataset([bag], aided_config), tmp_path / 'a',
                    show_progress=False)
    aided.train()
    checkpoint = tmp_path / 'a' / 'checkpoints' / 'step_0000001.safetensors'
    trained = {k: v.clone() for k, v in aided.model.state_dict().items()}

    loaded = load_model(checkpoint)  # what MapPredictor and insmapper eval do
    with torch.no_grad():
        assert PV_SEG not in loaded.eval()(torch.zeros(1, 6, 3, 48, 80),
                                           torch.eye(4).expand(1, 6, 4, 4)).extras

    plain_set = BagDataset([bag], plain_config)
    plain = Trainer(plain_config, train, plain_set, tmp_path / 'b', show_progress=False)
    plain.init_weights(checkpoint)
    weights = plain.model.state_dict()
    assert all(torch.equal(trained[k], v) for k, v in weights.items())

    plain.save()  # and a checkpoint without the head into a model with it: the head is fresh
    torch.manual_seed(7)
    again = Trainer(aided_config, train, BagDataset([bag], aided_config), tmp_path / 'c',
                    show_progress=False)
    fresh = {k: v.clone() for k, v in again.model.state_dict().items()
             if k.startswith('pv_seg_head.')}
    again.init_weights(tmp_path / 'b' / 'checkpoints' / 'step_0000000.safetensors')
    after = again.model.state_dict()
    assert all(torch.equal(weights[k], after[k]) for k in weights)
    assert fresh and all(torch.equal(v, after[k]) for k, v in fresh.items())


def test_an_other_input_size_gives_a_mask_of_its_feature_grid():
    masks = rasterise_pv([_line(5.0, 30.0)], PROJECTIONS, (180, 330), STRIDE)
    assert masks.shape == (2, 1, 12, 21)  # 'same' padding rounds up
