import numpy as np
import pytest
import torch
from model_helpers import random_images, ring_rig, tiny_config

from insmapper_ros.errors import CalibrationError, ConfigError, InputError
from insmapper_ros.geometry import BevRange
from insmapper_ros.map_element import Category, MapElement
from insmapper_ros.model.checkpoint import save_checkpoint
from insmapper_ros.model.mapper import MapPredictor
from insmapper_ros.model.outputs import LayerOutput, ModelOutput
from insmapper_ros.model.postprocess import postprocess
from insmapper_ros.model.preprocess import preprocess_frame


@pytest.fixture(scope='module')
def predictor():
    return MapPredictor.from_config(tiny_config(), device='cpu')


@pytest.fixture(scope='module')
def frame():
    ks, ts = ring_rig(6)
    return random_images(6), ks, ts


def test_predict_returns_sorted_map_elements(predictor, frame):
    elements = predictor.predict(*frame)
    assert 0 < len(elements) <= 12  # Q * K = 3 * 4 for the tiny model
    assert all(isinstance(e, MapElement) and e.frame_id == 'base_link' for e in elements)
    scores = [e.score for e in elements]
    assert scores == sorted(scores, reverse=True)
    for e in elements:
        assert e.points_m.shape == (4, 2) and e.points_m.dtype == np.float64
        assert (np.abs(e.points_m[:, 0]) <= 30).all() and (np.abs(e.points_m[:, 1]) <= 15).all()
    assert predictor.last_timing.model_ms > 0 and predictor.last_timing.decode_ms > 0
    assert len(predictor.predict(*frame, max_elements=3)) == 3
    threshold = scores[len(scores) // 2]
    assert all(e.score >= threshold for e in predictor.predict(*frame, score_threshold=threshold))


def test_predict_raw_matches_the_model(predictor, frame):
    out = predictor.predict_raw(*frame)
    images, projections = preprocess_frame(*frame, predictor.config.input)
    with torch.no_grad():
        direct = predictor.model(images[None], projections[None])
    torch.testing.assert_close(out.pred_points, direct.pred_points)
    assert predictor.last_timing.decode_ms == 0.0


def test_from_checkpoint(predictor, frame, tmp_path):
    path = tmp_path / 'm.safetensors'
    save_checkpoint(predictor.model, path)
    other = MapPredictor.from_checkpoint(path, device='cpu')
    assert other.config == predictor.config and other.device.type == 'cpu'
    assert other.precision == 'fp32'
    a, b = predictor.predict(*frame), other.predict(*frame)
    assert [e.score for e in a] == [e.score for e in b]


def test_device_and_precision_validation():
    model = MapPredictor.from_config(tiny_config(), device='cpu').model
    with pytest.raises(ConfigError, match="device = 'tpu'"):
        MapPredictor(model, device='tpu')
    with pytest.raises(ConfigError, match="precision = 'int8'"):
        MapPredictor(model, device='cpu', precision='int8')
    with pytest.raises(ConfigError, match='fp16'):
        MapPredictor(model, device='cpu', precision='fp16')
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match='CUDA is not available'):
            MapPredictor(model, device='cuda')


def test_bf16_on_cpu_runs_close_to_fp32(frame):
    fp32 = MapPredictor.from_config(tiny_config(), device='cpu')
    bf16 = MapPredictor(fp32.model, device='cpu', precision='bf16')
    a, b = fp32.predict_raw(*frame), bf16.predict_raw(*frame)
    assert b.pred_points.dtype == torch.float32
    assert (a.pred_points - b.pred_points).abs().max() < 0.1


def test_camera_count_and_image_validation(predictor, frame):
    images, ks, ts = frame
    with pytest.raises(InputError, match='got 5 images'):
        predictor.predict(images[:5], ks[:5], ts[:5])
    bad = list(images)
    bad[2] = images[2].astype(np.float32)
    with pytest.raises(InputError, match='camera 2: image dtype must be uint8, got float32'):
        predictor.predict(bad, ks, ts)
    bad[2] = images[2][..., 0]
    with pytest.raises(InputError, match=r'camera 2: image must be HxWx3 RGB, got shape \(90, 1'):
        predictor.predict(bad, ks, ts)
    bad[2] = np.zeros((90, 160, 4), np.uint8)
    with pytest.raises(InputError, match=r'camera 2: .*\(90, 160, 4\)'):
        predictor.predict(bad, ks, ts)
    bad[2] = 'image'
    with pytest.raises(InputError, match='camera 2: image must be a numpy array'):
        predictor.predict(bad, ks, ts)


def test_calibration_validation(predictor, frame):
    images, ks, ts = frame
    k_bad = ks.copy()
    k_bad[4, 0, 2] = np.nan
    with pytest.raises(CalibrationError, match='camera 4: invalid intrinsics'):
        predictor.predict(images, k_bad, ts)
    k_bad = ks.copy()
    k_bad[1, 0, 0] = -5.0
    with pytest.raises(CalibrationError, match='camera 1: invalid intrinsics'):
        predictor.predict(images, k_bad, ts)
    t_bad = ts.copy()
    t_bad[3, 0, 3] = np.inf
    with pytest.raises(CalibrationError, match='camera 3: invalid base_from_optical'):
        predictor.predict(images, ks, t_bad)
    t_bad = ts.copy()
    t_bad[5, :3, :3] *= 2.0
    with pytest.raises(CalibrationError, match='camera 5: base_from_optical is not a rigid'):
        predictor.predict(images, ks, t_bad)
    with pytest.raises(CalibrationError, match='5 intrinsics'):
        predictor.predict(images, ks[:5], ts)


def test_output_options_validation(predictor, frame):
    with pytest.raises(InputError, match='score_threshold'):
        predictor.predict(*frame, score_threshold=1.5)
    with pytest.raises(InputError, match='max_elements'):
        predictor.predict(*frame, max_elements=0)


def test_preprocess_resizes_pads_and_scales_intrinsics():
    config = tiny_config()  # input 64 x 96
    ks, ts = ring_rig(6, width=160, height=90)
    images = [np.full((90, 160, 3), 200, np.uint8) for _ in range(6)]
    images[1] = np.full((45, 96, 3), 200, np.uint8)  # another size: scale 1, pad 19 rows
    ks[1] = np.array([[50.0, 0, 48], [0, 50.0, 22.5], [0, 0, 1]])
    tensor, projections = preprocess_frame(images, ks, ts, config.input)
    assert tensor.shape == (6, 3, 64, 96) and tensor.dtype == torch.float32
    # 160x90 -> scale 0.6 -> 96 x 54, padded with zeros below row 54
    expected = (200 - np.array(config.input.mean)) / np.array(config.input.std)
    np.testing.assert_allclose(tensor[0, :, :54].mean((1, 2)).numpy(), expected, rtol=1e-5)
    assert torch.all(tensor[0, :, 54:] == 0)
    assert torch.all(tensor[1, :, 45:] == 0) and torch.all(tensor[1, :, :45] != 0)
    # a point on camera 0's optical axis 10 m ahead lands on the scaled principal point
    point = np.array([10.0 + 1.0, 0.0, 1.6, 1.0])  # camera 0 sits at x = 1, z = 1.6
    uvz = projections[0].double().numpy() @ point
    np.testing.assert_allclose(uvz[:2] / uvz[2], [80 * 0.6, 45 * 0.6], atol=1e-4)


def _fake_output(points_norm: np.ndarray, logits: np.ndarray) -> ModelOutput:
    return ModelOutput(pred_logits=torch.tensor(logits, dtype=torch.float32)[None],
                       pred_points=torch.tensor(points_norm, dtype=torch.float32)[None])


def test_postprocess_topk_labels_and_metres():
    logits = np.full((2, 4), -10.0)
    logits[1, Category.BOUNDARY] = 2.0
    logits[0, Category.DIVIDER] = 1.0
    points = np.zeros((2, 3, 2))
    points[0] = [[0.0, 0.0], [0.5, 0.5], [1.0, 1.0]]
    points[1] = [[0.25, 0.5], [0.5, 0.5], [0.75, 0.5]]
    out = postprocess(_fake_output(points, logits), BevRange(), score_threshold=0.5)[0]
    assert [e.category for e in out] == [Category.BOUNDARY, Category.DIVIDER]
    np.testing.assert_allclose(out[0].points_m, [[-15.0, 0.0], [0.0, 0.0], [15.0, 0.0]],
                               atol=1e-5)
    np.testing.assert_allclose(out[1].points_m[[0, 2]], [[-30.0, -15.0], [30.0, 15.0]],
                               atol=1e-5)
    np.testing.assert_allclose(out[0].score, 1 / (1 + np.exp(-2.0)), rtol=1e-6)
    assert len(postprocess(_fake_output(points, logits), BevRange())[0]) == 8


def test_postprocess_closes_only_crossings_with_near_ends():
    logits = np.full((3, 4), -10.0)
    logits[0, Category.PED_CROSSING] = 3.0
    logits[1, Category.PED_CROSSING] = 2.0
    logits[2, Category.BOUNDARY] = 1.0
    ring = np.array([[0.5, 0.5], [0.6, 0.5], [0.6, 0.6], [0.5, 0.6], [0.505, 0.505]])
    open_line = np.array([[0.1, 0.1], [0.2, 0.1], [0.3, 0.1], [0.4, 0.1], [0.5, 0.1]])
    points = np.stack([ring, open_line, ring])  # ring ends 0.34 m apart
    out = postprocess(_fake_output(points, logits), BevRange(), score_threshold=0.5)[0]
    assert [e.closed for e in out] == [True, False, False]
    np.testing.assert_array_equal(out[0].points_m[0], out[0].points_m[-1])
    assert not np.array_equal(out[2].points_m[0], out[2].points_m[-1])
    strict = postprocess(_fake_output(points, logits), BevRange(), score_threshold=0.5,
                         close_tolerance_m=0.1)[0]
    assert not strict[0].closed


def test_layer_output_also_decodes():
    out = LayerOutput(pred_logits=torch.zeros(2, 3, 4), pred_points=torch.rand(2, 3, 5, 2))
    decoded = postprocess(out, BevRange(), max_elements=4)
    assert len(decoded) == 2 and all(len(d) == 4 for d in decoded)


def test_seven_camera_rig_predicts():
    config = tiny_config(num_cameras=7)
    ks, ts = ring_rig(7)
    predictor = MapPredictor.from_config(config, device='cpu')
    elements = predictor.predict(random_images(7), ks, ts, max_elements=5)
    assert len(elements) == 5
    with pytest.raises(InputError, match='expects 7 cameras'):
        predictor.predict(random_images(6), ks[:6], ts[:6])


@pytest.mark.slow
@pytest.mark.parametrize('name', ['small', 'paper_r50'])
def test_presets_predict_a_full_size_frame(name):
    """Each preset runs end to end on CPU on six 1600x900 images (paper_r50 takes seconds)."""
    from insmapper_ros.model.config import preset

    ks, ts = ring_rig(6, width=1600, height=900, focal=1266.0)
    predictor = MapPredictor.from_config(preset(name), device='cpu')
    elements = predictor.predict(random_images(6, width=1600, height=900), ks, ts)
    assert len(elements) == 50
    assert all(e.points_m.shape == (20, 2) for e in elements)
