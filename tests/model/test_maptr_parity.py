"""Exact parity of the ``maptr_nano`` preset with MapTR's own code (shared/fixtures/maptr_nano).

The fixture holds a random MapTR-nano state dict, two input cases (a nuScenes-like rig with zero
can_bus; a perturbed rig at another resolution with a plausible can_bus) and the outputs MapTR's
original code computed for them. The weights go through the real import path (an mmcv ``.pth``
-> ``import_maptr`` -> our ``.safetensors`` -> ``load_model``); :func:`run_maptr` then gets
MapTR's inputs and must reproduce every decoder layer, the BEV embedding, the neck features, the
projection and the post-processed predictions.

Tolerances: the computation is the same, in float32, but not in the same order (our backbone
runs channels-last oneDNN convolutions, one thread; MapTR ran NCHW with two threads). MapTR
rerun by itself with one thread already differs by 4.8e-7 in logits and 1.9e-6 in the BEV
embedding (fixture verification.json). Measured here: logits 1e-6, normalised points 1.3e-6,
BEV 2.9e-6, neck features 8e-6 (values up to ~50), result points 8e-5 m. The asserted bounds are
10-25x those, far below anything that changes a map (1e-4 normalised = 6 mm), and far above
reduction-order noise on another CPU. Integer results (projection validity, the selected
(query, class) pairs) must be identical: the fixture's GKT taps are at least 2.9e-5 feature
pixels from a rounding tie and the 50th / 51st logits 1.8e-3 apart.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from insmapper_ros.model import load_model
from insmapper_ros.model.gkt import MAPTR_MIN_DEPTH, project_points
from insmapper_ros.model.import_maptr import import_maptr
from insmapper_ros.model.maptr_parity import run_maptr
from tests.model.maptr_helpers import (
    assert_selections_match,
    fixture_dir,
    load_case,
    max_diff,
    save_mmcv_checkpoint,
)

LOGIT_TOL = 2e-5
POINT_NORM_TOL = 2e-5
BEV_TOL = 5e-5
FEAT_TOL = 2e-4
POINT_M_TOL = 2e-3
SCORE_TOL = 1e-6


@pytest.fixture(scope='module')
def nano(tmp_path_factory):
    from safetensors.torch import load_file
    torch.set_num_threads(1)
    state = load_file(str(fixture_dir() / 'weights.safetensors'))
    folder = tmp_path_factory.mktemp('maptr')
    pth = save_mmcv_checkpoint(state, folder / 'maptr_nano_r18_110e.pth')
    out = folder / 'maptr_nano.safetensors'
    _, report = import_maptr(pth, out)  # preset detected from the shapes
    assert report.preset == 'maptr_nano' and report.mapped == 239
    return load_model(out, expected_preset='maptr_nano')



@pytest.fixture(scope='module', params=[0, 1], ids=['case_0', 'case_1'])
def case(request, nano):
    inputs, outputs, img = load_case(request.param)
    hp, wp = (int(v) for v in inputs['img_shape'][0][:2])
    result = run_maptr(nano, torch.from_numpy(img), inputs['lidar2img'][None], (hp, wp),
                       inputs['can_bus_raw'][None])
    return inputs, outputs, result


def test_decoder_layers_match_maptr(case):
    _, outputs, result = case
    assert result.all_cls_scores.shape == outputs['all_cls_scores'].shape
    assert result.all_pts_preds.shape == outputs['all_pts_preds'].shape
    assert max_diff(result.all_cls_scores, outputs['all_cls_scores']) < LOGIT_TOL
    assert max_diff(result.all_pts_preds, outputs['all_pts_preds']) < POINT_NORM_TOL
    assert max_diff(result.all_bbox_preds, outputs['all_bbox_preds']) < POINT_NORM_TOL


def test_bev_embedding_and_features_match_maptr(case):
    _, outputs, result = case
    bev = result.bev_embed[0]
    if 'bev_embed' in outputs:
        assert max_diff(bev, outputs['bev_embed']) < BEV_TOL
    else:
        assert max_diff(bev[outputs['bev_embed_sub_index']], outputs['bev_embed_sub']) < BEV_TOL
        sums = bev.double().sum(1)
        assert max_diff(sums, outputs['bev_embed_channel_sum']) < 256 * BEV_TOL
        sqsums = (bev.double() ** 2).sum(1)
        assert max_diff(sqsums, outputs['bev_embed_channel_sqsum']) < 0.05
    assert max_diff(result.img_feats[0], outputs['img_feats']) < FEAT_TOL


def test_projection_matches_maptr_point_sampling(case, nano):
    inputs, outputs, _ = case
    vt = nano.view_transform
    hp, wp = (int(v) for v in inputs['img_shape'][0][:2])
    lidar2img = torch.tensor(inputs['lidar2img'][None], dtype=torch.float32)
    uv_norm, valid = project_points(vt.pillar_points_m, lidar2img, (hp, wp), MAPTR_MIN_DEPTH)
    # ours (B, N, L, Z, 2) vs MapTR's (N, B, L, Z, 2)
    assert np.array_equal(valid.transpose(0, 1).numpy(), outputs['bev_mask'])
    assert max_diff(uv_norm.transpose(0, 1), outputs['reference_points_cam']) < 1e-6



def test_postprocessed_predictions_match_maptr(case):
    _, outputs, result = case
    pred = result.predictions[0]
    assert_selections_match(pred, outputs, SCORE_TOL, POINT_M_TOL)
    assert bool((pred.scores_3d[:-1] >= pred.scores_3d[1:]).all())


def test_can_bus_reaches_the_bev_queries(nano):
    inputs, outputs, img = load_case(1)  # the case with a non-zero can_bus
    assert np.any(outputs['can_bus_seen_by_model'])
    hp, wp = (int(v) for v in inputs['img_shape'][0][:2])
    runs = [run_maptr(nano, torch.from_numpy(img), inputs['lidar2img'][None], (hp, wp), bus)
            for bus in (inputs['can_bus_raw'][None], np.zeros((1, 18)))]
    # zeroing it moves the BEV far beyond the parity tolerance: the parity test sees can_bus
    assert max_diff(runs[1].bev_embed, runs[0].bev_embed.numpy()) > 100 * BEV_TOL
