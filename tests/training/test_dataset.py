import numpy as np
import pytest
import torch
from training_helpers import TINY_HEIGHT, TINY_WIDTH, make_bags, tiny_model_config

import msg_conversions.image as image_module
from insmapper_ros.bags import read_frames, read_rig
from insmapper_ros.convert.make_worlds import parse_seeds
from insmapper_ros.errors import ConfigError, DataError
from insmapper_ros.model.config import InputConfig
from insmapper_ros.model.preprocess import preprocess_frame
from insmapper_ros.training.augment import grid_mask, photometric_distortion
from insmapper_ros.training.config import TrainConfig
from insmapper_ros.training.dataset import BagDataset
from insmapper_ros.training.schedule import build_optimizer, lr_factor, set_lr


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    return make_bags(tmp_path_factory.mktemp('worlds') / 'w', '0:2', poses=2)


def _forbid_decoding(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError('an image was decoded')
    monkeypatch.setattr(image_module, 'image_msg_to_rgb', fail)
    monkeypatch.setattr(image_module, 'compressed_to_rgb', fail)


def test_bags_hold_rendered_frames_with_ground_truth(bags):
    assert len(bags) == 2
    rig = read_rig(bags[0])
    assert len(rig.cameras) == 6
    frames = list(read_frames(bags[0]))
    assert len(frames) == 2
    assert all(f.ground_truth for f in frames)
    assert frames[0].rgb('cam_front').shape == (TINY_HEIGHT, TINY_WIDTH, 3)


def test_sample_equals_preprocess_frame_on_decoded_images(bags):
    config = tiny_model_config()
    dataset = BagDataset(bags[:1], config)
    rig = read_rig(bags[0])
    frame = next(iter(read_frames(bags[0])))
    images = [frame.rgb(c) for c in rig.camera_names]
    ref_images, ref_proj = preprocess_frame(images, [c.intrinsics for c in rig.cameras],
                                            [c.base_from_optical for c in rig.cameras],
                                            config.input)
    sample = dataset.sample(0)
    torch.testing.assert_close(sample.images, ref_images)
    torch.testing.assert_close(sample.projections, ref_proj)
    assert sample.targets.num_instances == len(frame.ground_truth)
    assert sample.targets.points_norm.shape[1:] == (config.queries.num_points - 1,
                                                    config.queries.num_points, 2)


def test_cache_decodes_once_and_epochs_decode_nothing(bags, tmp_path, monkeypatch):
    config = tiny_model_config()
    first = BagDataset(bags, config, tmp_path / 'cache')
    assert len(first) == 4
    assert first.decoded_images == 4 * 6
    reference = [first.sample(i, seed=i, photometric=True) for i in range(len(first))]
    _forbid_decoding(monkeypatch)
    for _epoch in range(2):
        for i in range(len(first)):
            first.sample(i, seed=i, photometric=True)
    assert first.decoded_images == 4 * 6
    second = BagDataset(bags, config, tmp_path / 'cache')
    assert second.decoded_images == 0
    for i, ref in enumerate(reference):
        again = second.sample(i, seed=i, photometric=True)
        assert torch.equal(again.images, ref.images)
        assert torch.equal(again.targets.points_norm, ref.targets.points_norm)
        assert [e.category for e in second.frame(i).ground_truth] == [
            e.category for e in first.frame(i).ground_truth]


def test_cache_is_keyed_by_input_size(bags, tmp_path):
    config = tiny_model_config()
    BagDataset(bags[:1], config, tmp_path / 'cache')
    other = config.replace(input=InputConfig(height=32, width=64))
    dataset = BagDataset(bags[:1], other, tmp_path / 'cache')
    assert dataset.decoded_images == 2 * 6
    assert dataset.frame(0).images[0].shape[0] <= 32


def test_wrong_camera_count_names_it(bags):
    config = tiny_model_config()
    config = config.replace(input=InputConfig(num_cameras=7, height=48, width=80))
    with pytest.raises(DataError, match='6 cameras'):
        BagDataset(bags[:1], config)


def test_missing_bag_is_a_data_error(tmp_path):
    with pytest.raises(DataError, match='does not exist'):
        BagDataset([tmp_path / 'nope'], tiny_model_config())


def test_photometric_distortion_is_seeded():
    image = np.random.default_rng(0).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    a = photometric_distortion(image, np.random.default_rng(5))
    b = photometric_distortion(image, np.random.default_rng(5))
    assert a.dtype == np.uint8 and a.shape == image.shape
    assert np.array_equal(a, b)
    changed = [not np.array_equal(photometric_distortion(image, np.random.default_rng(s)), image)
               for s in range(10)]
    assert sum(changed) >= 8


def test_grid_mask_zeroes_part_of_every_image():
    images = torch.ones(2, 3, 3, 40, 60)
    masked = grid_mask(images, np.random.default_rng(1), prob=1.0)
    zero = (masked == 0).float().mean().item()
    assert 0.05 < zero < 0.95
    # one mask for the whole batch, as upstream
    assert torch.equal(masked[0, 0], masked[1, 2])
    untouched = grid_mask(images, np.random.default_rng(1), prob=0.0)
    assert torch.equal(untouched, images)


def test_lr_schedule_warmup_cosine_and_backbone_factor():
    config = TrainConfig(lr=6e-4, warmup_steps=10, max_steps=100)
    assert lr_factor(0, config) == pytest.approx(1 / 3)
    assert lr_factor(5, config) == pytest.approx((1 - 0.5 * (2 / 3)) * lr_factor(5, config.replace(
        warmup_steps=0)), rel=1e-9)
    assert lr_factor(100, config) == pytest.approx(1e-3)
    factors = [lr_factor(s, config) for s in range(10, 101)]
    assert all(a >= b for a, b in zip(factors, factors[1:], strict=False))
    model = torch.nn.Module()
    model.backbone = torch.nn.Linear(2, 2)
    model.head = torch.nn.Linear(2, 2)
    optimizer = build_optimizer(model, config)
    set_lr(optimizer, 50, config)
    lrs = {g['name']: g['lr'] for g in optimizer.param_groups}
    assert lrs['backbone'] == pytest.approx(0.1 * lrs['head'])
    assert lrs['head'] == pytest.approx(6e-4 * lr_factor(50, config))


def test_parse_seeds():
    assert parse_seeds('0:3') == [0, 1, 2]
    assert parse_seeds('5') == [5]
    assert parse_seeds('1,4:6') == [1, 4, 5]
    with pytest.raises(ConfigError, match="'3:1'"):
        parse_seeds('3:1')
    with pytest.raises(ConfigError, match="'x'"):
        parse_seeds('x')


def test_make_worlds_is_deterministic(tmp_path, bags):
    again = make_bags(tmp_path / 'again', '0:1', poses=2)
    a = [f.rgb('cam_front') for f in read_frames(bags[0])]
    b = [f.rgb('cam_front') for f in read_frames(again[0])]
    assert again[0].name == bags[0].name
    # the finished bag's storage file carries the bag's own name; no temporary folder is left
    assert sorted(f.name for f in again[0].iterdir()) == sorted([f'{again[0].name}.mcap',
                                                                 'metadata.yaml'])
    assert sorted(p.name for p in again[0].parent.iterdir()) == [again[0].name]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_rasterise_elements_draws_lines_in_their_cells():
    from insmapper_ros.geometry import BevRange
    from insmapper_ros.map_element import MapElement
    from insmapper_ros.training.bev_seg import rasterise_elements

    bev_range = BevRange(-30.0, 30.0, -15.0, 15.0)
    # x from -30 to 30 at y = 1.0 m: cell j = floor((1 + 15) / 3) = 5 of 10 (3 m cells)
    along_x = MapElement(category=2, points_m=np.array([[-29.9, 1.0], [29.9, 1.0]]))
    # a short divider near the front left corner: x 24..27, y 10..10
    corner = MapElement(category=0, points_m=np.array([[24.5, 10.5], [27.5, 10.5]]))
    mask = rasterise_elements([along_x, corner], 4, 20, 10, bev_range)
    assert mask.shape == (4, 20, 10)
    assert mask[2, :, 5].all() and mask[2].sum() == 20
    assert mask[0].sum() > 0 and mask[0][18, 8] == 1 and mask[0][:16].sum() == 0
    merged = rasterise_elements([along_x, corner], 1, 20, 10, bev_range)
    assert merged.shape == (1, 20, 10)
    assert np.array_equal(merged[0], np.maximum(mask[0], mask[2]))


def test_expand_bags_skips_hidden_partial_folders(tmp_path):
    from insmapper_ros.bags.frames import expand_bags

    for name in ('b', 'a', '.a.partial-123'):
        (tmp_path / name).mkdir()
        (tmp_path / name / 'metadata.yaml').write_text('rosbag2_bagfile_information: {}\n')
    assert expand_bags([tmp_path]) == [tmp_path / 'a', tmp_path / 'b']
    # a hidden bag named on its own is still taken as given
    assert expand_bags([tmp_path / '.a.partial-123']) == [tmp_path / '.a.partial-123']
    (tmp_path / 'empty').mkdir()
    (tmp_path / 'empty' / '.x.partial-1').mkdir()
    (tmp_path / 'empty' / '.x.partial-1' / 'metadata.yaml').write_text('{}\n')
    with pytest.raises(DataError, match='neither a bag'):
        expand_bags([tmp_path / 'empty'])
