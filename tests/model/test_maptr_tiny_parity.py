"""Parity of the ``maptr_tiny`` preset with MapTR's own code (tests/model/maptr_tiny).

The nano parity (test_maptr_parity.py) covers ResNet-18, 2 decoder layers, a 80 x 40 BEV and
MapTR's inputs at 0.2 scale. MapTR-tiny, the configuration with released nuScenes weights, runs
ResNet-50 (bottleneck blocks, a 2048-channel neck input), 6 decoder layers, a 200 x 100 BEV and
images at 0.5 scale; this test holds our model against MapTR's code there, with other weights,
two other rigs (nuScenes' at the real 800 x 480 input, and a perturbed 1920 x 1080 rig) and
non-zero can_bus values. The fixture was made by ``maptr_tiny/make_tiny_reference.py`` with
hustvl/MapTR at a6872d8 on CPU; weights and images are rebuilt here from their seeds
(``maptr_tiny/synthetic.py``) and checked against the stored checksums first. The weights go
through the real import path (a MapTR ``.pth`` -> ``import_maptr`` -> ``load_model``).

Tolerances: the same float32 computation in another order (our channels-last oneDNN
convolutions vs MapTR's NCHW). Up to the BEV the difference stays at rounding level (measured
3.7e-6 in the BEV embedding, 3.3e-5 in neck features of size 12). The decoder then amplifies
it about 4x per layer, because random weights make the deformable sampling very sensitive to
the reference points: measured at layers 1..6 (logits) 8.6e-7, 1.5e-6, 5.0e-6, 3.5e-5,
9.9e-5, 5.1e-4, and points up to 1.0e-3 at layer 6. MapTR's own code does the same against
itself: rerun on 2 threads instead of 1 it differs by 3.1e-4 in logits and 7.9e-4 in points
(``make_tiny_reference.py --verify --threads 2``). So layer 1 is held tight (2e-5) and every
layer within 3e-3, about 3x our worst and 4x MapTR's own spread; results in metres and scores
follow (x 60 m, x 1/4). Integer results must be identical: the projection's validity and the
selected (query, class) pairs (the 50th / 51st logits are 1.4e-3 apart in case 0, 9x our
last-layer difference, and the projection matches MapTR's bit for bit, so no GKT tap rounds
the other way).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from insmapper_ros.model import load_model
from insmapper_ros.model.gkt import MAPTR_MIN_DEPTH, project_points
from insmapper_ros.model.import_maptr import import_maptr
from insmapper_ros.model.maptr_parity import run_maptr
from tests.model.maptr_helpers import (
    assert_selections_match,
    maptr_image_tensor,
    max_diff,
    save_mmcv_checkpoint,
)
from tests.model.maptr_tiny.synthetic import (
    checksum,
    read_entries,
    synthetic_images,
    synthetic_state_dict,
)

FIXTURE = Path(__file__).with_name('maptr_tiny')
INFO = json.loads((FIXTURE / 'fixture_info.json').read_text())

FIRST_LAYER_TOL = 2e-5
LAYER_TOL = 3e-3
BEV_TOL = 5e-5
FEAT_TOL = 5e-4
POINT_M_TOL = 60 * LAYER_TOL
SCORE_TOL = LAYER_TOL / 4


@pytest.fixture(scope='module')
def tiny(tmp_path_factory):
    entries = read_entries((FIXTURE / 'state_dict_keys.txt').read_text())
    state = synthetic_state_dict(entries, INFO['weight_seed'])
    # a changed torch generator would fail here, not as a parity mismatch
    assert checksum(state) == pytest.approx(INFO['weights_abs_sum'], rel=1e-9)
    folder = tmp_path_factory.mktemp('maptr_tiny')
    pth = save_mmcv_checkpoint(state, folder / 'maptr_tiny_r50_24e.pth')
    out = folder / 'maptr_tiny.safetensors'
    _, report = import_maptr(pth, out)  # preset detected from the shapes
    assert report.preset == 'maptr_tiny'
    return load_model(out, expected_preset='maptr_tiny')



def _case_inputs(ci: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray]:
    inputs = dict(np.load(FIXTURE / f'case_{ci}.npz'))
    outputs = dict(np.load(FIXTURE / f'outputs_case_{ci}.npz'))
    meta = INFO['cases'][f'case_{ci}']
    u8 = synthetic_images(meta['img_seed'], 6, *meta['image_hw'])
    assert checksum([u8]) == meta['images_abs_sum']
    return inputs, outputs, maptr_image_tensor(u8.numpy(), inputs)


@pytest.fixture(scope='module', params=[0, 1], ids=['case_0', 'case_1'])
def case(request, tiny):
    inputs, outputs, img = _case_inputs(request.param)
    hp, wp = (int(v) for v in inputs['img_shape'][0][:2])
    result = run_maptr(tiny, torch.from_numpy(img), inputs['lidar2img'][None], (hp, wp),
                       inputs['can_bus_raw'][None])
    return inputs, outputs, result


def test_every_decoder_layer_matches_maptr(case):
    _, outputs, result = case
    assert result.all_cls_scores.shape == outputs['all_cls_scores'].shape == (6, 1, 50, 3)
    assert result.all_pts_preds.shape == outputs['all_pts_preds'].shape
    for name in ('all_cls_scores', 'all_pts_preds', 'all_bbox_preds'):
        ours, theirs = getattr(result, name), outputs[name]
        assert max_diff(ours[0], theirs[0]) < FIRST_LAYER_TOL, name
        assert max_diff(ours, theirs) < LAYER_TOL, name


def test_bev_embedding_and_neck_features_match_maptr(case):
    _, outputs, result = case
    bev = result.bev_embed[0]
    assert bev.shape == (200 * 100, 256)
    assert max_diff(bev[outputs['bev_embed_sub_index']], outputs['bev_embed_sub']) < BEV_TOL
    assert max_diff(bev.double().sum(1), outputs['bev_embed_channel_sum']) < 256 * BEV_TOL
    sqsum = (bev.double() ** 2).sum(1)
    assert max_diff(sqsum, outputs['bev_embed_channel_sqsum']) < 1e-5 * float(sqsum.max())
    feats = result.img_feats[0][:, :, outputs['img_feats_channels']]
    assert max_diff(feats, outputs['img_feats_sub']) < FEAT_TOL


def test_projection_matches_maptr_point_sampling(case, tiny):
    inputs, outputs, _ = case
    hp, wp = (int(v) for v in inputs['img_shape'][0][:2])
    lidar2img = torch.tensor(inputs['lidar2img'][None], dtype=torch.float32)
    uv_norm, valid = project_points(tiny.view_transform.pillar_points_m, lidar2img, (hp, wp),
                                    MAPTR_MIN_DEPTH)
    index = torch.from_numpy(outputs['bev_embed_sub_index'])
    # ours (B, N, L, Z, 2) vs MapTR's (N, B, L, Z, 2), at the stored BEV cells
    assert np.array_equal(valid.transpose(0, 1)[:, :, index].numpy(), outputs['bev_mask_sub'])
    assert max_diff(uv_norm.transpose(0, 1)[:, :, index],
                     outputs['reference_points_cam_sub']) < 1e-6



def test_postprocessed_predictions_match_maptr(case):
    _, outputs, result = case
    pred = result.predictions[0]
    assert_selections_match(pred, outputs, SCORE_TOL, POINT_M_TOL)


def test_the_fixture_carries_signal():
    # The synthetic weights keep activations alive through ResNet-50 and six decoder layers:
    # a parity over numbers that collapsed to ~0 would pass for a wrong network.
    for ci in (0, 1):
        stats = INFO['cases'][f'case_{ci}']['stats']
        assert stats['img_feats']['mean_abs'] > 0.05
        assert stats['bev_embed']['mean_abs'] > 0.05
        outputs = dict(np.load(FIXTURE / f'outputs_case_{ci}.npz'))
        last = outputs['last_pts_preds'][0]
        assert last.std(axis=(0, 1)).min() > 0.02  # lines spread over the BEV, not one point
        assert np.ptp(outputs['last_cls_scores']) > 1.0
