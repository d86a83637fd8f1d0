"""MapTR presets in our pipeline: fixed-scale preprocessing, the BEV frame, can_bus, MapPredictor.

The fixture's rig (``cam2ego``, ``lidar2ego``, ``cam_intrinsic``) and its ``lidar2img`` (built by
MapTR's ``get_data_info`` and ``RandomScaleImageMultiViewImage``) hold our preprocessing and frame
conversion against MapTR's; the MapPredictor end-to-end check feeds the fixture's
network-resolution images through ``MapPredictor.predict`` (scale 1.0, intrinsics pre-scaled) and
compares the base_link map with MapTR's lidar-frame result moved by ``lidar2ego``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from insmapper_ros.errors import ConfigError, InputError
from insmapper_ros.geometry import invert_transform, transform_points
from insmapper_ros.model import build_model, preset
from insmapper_ros.model.bev_frame import (
    BevFrame,
    default_base_from_bev,
    parse_pose,
    pose_transform,
)
from insmapper_ros.model.config import InputConfig
from insmapper_ros.model.mapper import MapPredictor
from insmapper_ros.model.preprocess import fixed_scale_size, preprocess_frame
from tests.model.maptr_helpers import fixture_dir, load_case


def _metas(case: int) -> dict:
    return json.loads((fixture_dir() / f'case_{case}_metas.json').read_text())


def test_default_bev_frame_is_the_nuscenes_lidar_pose():
    lidar2ego = np.array(_metas(0)['lidar2ego'])
    np.testing.assert_allclose(default_base_from_bev('nuscenes_lidar'), lidar2ego, atol=1e-12)
    assert np.array_equal(default_base_from_bev('base_link'), np.eye(4))
    # x_lidar = -y_ego, y_lidar = x_ego: a point 10 m ahead of the lidar is at x_base = 10.94
    ahead = transform_points(default_base_from_bev('nuscenes_lidar'), np.array([[0.0, 10.0]]))
    np.testing.assert_allclose(ahead, [[10.943713, 0.0]], atol=1e-12)


def test_pose_parsing_round_trip():
    pose = parse_pose('1.5, -0.2 1.8 -90 2 1')
    np.testing.assert_allclose(pose, pose_transform(1.5, -0.2, 1.8, -90.0, 2.0, 1.0))
    points = np.array([[3.0, 4.0, 0.0], [-7.5, 12.0, -1.8]])
    back = transform_points(invert_transform(pose), transform_points(pose, points))
    np.testing.assert_allclose(back, points, atol=1e-12)
    np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-12)
    for bad in ('1 2 3', 'a b c d', '1 2 3 nan'):
        with pytest.raises(ConfigError, match='BEV frame pose'):
            parse_pose(bad)


@pytest.mark.parametrize('case', [0, 1])
def test_fixed_scale_sizes_and_lidar2img_match_maptr(case):
    inputs, _, _ = load_case(case)
    metas = _metas(case)
    raw_w, raw_h = metas['raw_image_size_wh']
    config = preset('maptr_nano').input
    new_h, new_w, pad_h, pad_w = fixed_scale_size(raw_h, raw_w, config)
    assert (new_h, new_w) == tuple(inputs['ori_shape'][0][:2])
    assert (pad_h, pad_w) == tuple(inputs['img_shape'][0][:2])
    lidar2ego = np.array(metas['lidar2ego'])
    bev_from_optical = [invert_transform(lidar2ego) @ c for c in inputs['cam2ego']]
    images = [np.zeros((raw_h, raw_w, 3), np.uint8)] * 6
    ks = inputs['cam_intrinsic'][:, :3, :3]
    tensor, projections = preprocess_frame(images, ks, bev_from_optical, config)
    assert tensor.shape == (6, 3, pad_h, pad_w)
    np.testing.assert_allclose(projections.numpy(), inputs['lidar2img'], rtol=1e-6, atol=1e-3)


def test_fixed_scale_normalises_before_resizing_and_pads_with_zeros():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (90, 160, 3), dtype=np.uint8)
    config = InputConfig(resize='fixed_scale', scale=0.5)
    tensor, _ = preprocess_frame([image] * 6, [np.diag([100.0, 100.0, 1.0])] * 6,
                                 [np.eye(4)] * 6, config)
    assert tensor.shape == (6, 3, 64, 96)  # 45 x 80 padded to multiples of 32
    # mmcv: imnormalize (float32) then imresize (cv2 bilinear) of the float image
    import cv2
    mean = np.array(config.mean, np.float32)
    stdinv = (1 / np.array(config.std, np.float64)).astype(np.float32)
    expected = cv2.resize((image.astype(np.float32) - mean) * stdinv, (80, 45),
                          interpolation=cv2.INTER_LINEAR)
    np.testing.assert_array_equal(tensor[0, :, :45, :80].numpy(), expected.transpose(2, 0, 1))
    assert not tensor[:, :, 45:].any() and not tensor[:, :, :, 80:].any()
    with pytest.raises(InputError, match='one resolution for all cameras'):
        preprocess_frame([image] * 5 + [image[:80]], [np.diag([100.0, 100.0, 1.0])] * 6,
                         [np.eye(4)] * 6, config)


@pytest.fixture(scope='module')
def nano_predictor():
    from safetensors.torch import load_file

    from insmapper_ros.model.checkpoint import load_state
    from insmapper_ros.model.import_maptr import convert_state_dict
    torch.set_num_threads(1)
    config = preset('maptr_nano')
    # scale 1.0: the fixture's images are already at network resolution
    config = config.replace(input=InputConfig(height=192, width=320, resize='fixed_scale',
                                              scale=1.0))
    state = load_file(str(fixture_dir() / 'weights.safetensors'))
    model = build_model(config)
    load_state(model, convert_state_dict(state, config)[0])
    return MapPredictor(model, device='cpu')


@pytest.mark.parametrize('case', [0, 1])
def test_predictor_predicts_maptr_map_in_base_link(nano_predictor, case):
    inputs, outputs, _ = load_case(case)
    lidar2ego = np.array(_metas(case)['lidar2ego'])
    ks = inputs['cam_intrinsic'][:, :3, :3] * np.array([[0.2], [0.2], [1.0]])
    images = list(inputs['img_u8'])
    # the BEV frame of this case is its own lidar pose (the default is the nuScenes lidar pose)
    original, nano_predictor.base_from_bev = nano_predictor.base_from_bev, lidar2ego
    try:
        raw = nano_predictor.predict_raw(images, ks, inputs['cam2ego'],
                                         can_bus=inputs['can_bus_raw'])
        elements = nano_predictor.predict(images, ks, inputs['cam2ego'],
                                          can_bus=inputs['can_bus_raw'])
    finally:
        nano_predictor.base_from_bev = original
    # normalisation by 1/std instead of /std and float64 -> float32 projections: tiny changes
    assert np.abs(raw.pred_logits.numpy() - outputs['last_cls_scores']).max() < 1e-4
    assert np.abs(raw.pred_points.numpy() - outputs['last_pts_preds']).max() < 1e-4
    assert len(elements) == 50 and all(e.frame_id == 'base_link' for e in elements)
    expected = transform_points(lidar2ego, outputs['result_pts_3d'].reshape(-1, 2))
    ours = np.concatenate([e.points_m for e in elements if not e.closed])
    # every predicted line point is one of MapTR's, moved to base_link (order may swap on ties)
    dist = np.abs(ours[:, None] - expected[None]).max(-1).min(1)
    assert dist.max() < 0.01
    assert sorted(e.category for e in elements) == sorted(outputs['result_labels_3d'].tolist())


def test_predictor_bev_frame_is_configurable(nano_predictor):
    inputs, _, _ = load_case(0)
    ks = inputs['cam_intrinsic'][:, :3, :3] * np.array([[0.2], [0.2], [1.0]])
    images = list(inputs['img_u8'])
    default = nano_predictor.predict(images, ks, inputs['cam2ego'])
    original = nano_predictor.base_from_bev
    try:
        # the same rig seen from a BEV frame 2 m further ahead: a different map
        nano_predictor.base_from_bev = parse_pose('2.943713 0 1.84023 -90')
        moved = nano_predictor.predict(images, ks, inputs['cam2ego'])
    finally:
        nano_predictor.base_from_bev = original
    shifts = [np.abs(a.points_m - b.points_m).max() for a, b in zip(default, moved, strict=True)]
    assert max(shifts) > 0.5
    with pytest.raises(ConfigError, match='predicts in base_link'):
        small = MapPredictor(build_model(preset('small')), device='cpu')
        small.base_from_bev = parse_pose('1 0 0 0')


def test_bev_frame_moves_cameras_in_and_is_a_no_op_in_base_link():
    base_from_optical = [pose_transform(1.0, 0.5, 1.6, 30.0),
                         pose_transform(-1.0, 0.0, 1.5, 180.0)]
    bev = BevFrame.from_pose(parse_pose('0.9 0.1 1.8 -88'))
    in_bev = bev.cameras_to_bev(base_from_optical)
    for t, moved in zip(base_from_optical, in_bev, strict=True):
        assert not np.allclose(moved, t)
        np.testing.assert_allclose(bev.base_from_bev @ moved, t, atol=1e-12)
    identity = BevFrame.default('base_link')
    assert identity.is_base_link and not bev.is_base_link
    assert identity.cameras_to_bev(base_from_optical) is base_from_optical
    for bad in (np.eye(3), np.full((4, 4), np.nan)):
        with pytest.raises(ConfigError, match='finite 4x4'):
            BevFrame.from_pose(bad)


def test_elements_to_base_moves_points():
    from insmapper_ros.map_element import MapElement
    element = MapElement(category=0, points_m=np.array([[0.0, 0.0], [1.0, 0.0]]),
                         frame_id='bev')
    moved = BevFrame.default('nuscenes_lidar').elements_to_base([element])[0]
    np.testing.assert_allclose(moved.points_m, [[0.943713, 0.0], [0.943713, -1.0]], atol=1e-12)
    assert moved.frame_id == 'base_link'
