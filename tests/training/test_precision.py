"""bf16 autocast training: the geometry stays float32, so bf16 and fp32 gradients agree.

Without the float32 heads, refinement and GKT projection, the then shipped ``small`` checkpoint's
gradient on two sample-bag frames was 148,133 in bf16 against 90.8 in fp32 (cosine -0.13): the
refined points of a line coincided in bf16 and the direction loss of a zero-length segment
exploded. With them: ratio 1.00, cosine 0.94 (``small``), 0.97 (``small_lite``, shipped now).
"""

from pathlib import Path

import pytest
import torch

from insmapper_ros.model.checkpoint import load_state, read_checkpoint
from insmapper_ros.model.insmapper import build_model
from insmapper_ros.model.postprocess import bev_range_of
from insmapper_ros.training.dataset import BagDataset, collate
from insmapper_ros.training.losses import SetCriterion
from insmapper_ros.training.trainer import _float_output

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / 'insmapper_ros' / 'checkpoints' / 'insmapper_small_lite.safetensors'
SAMPLE_BAG = ROOT / 'bags' / 'sample_nuscenes'


def _gradient(model, criterion, images, projections, targets, dtype):
    model.zero_grad(set_to_none=True)
    torch.manual_seed(1)  # the same dropout and blocking in both runs
    with torch.autocast('cpu', dtype=dtype or torch.bfloat16, enabled=dtype is not None):
        output = model(images, projections)
    criterion(_float_output(output), targets)['loss'].backward()
    return torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None])


def test_bf16_and_fp32_gradients_of_the_trained_model_agree(one_thread):
    checkpoint = read_checkpoint(SHIPPED)
    model = build_model(checkpoint.config)
    load_state(model, checkpoint.state_dict)
    model.train()
    dataset = BagDataset([SAMPLE_BAG], checkpoint.config)
    images, projections, targets = collate([dataset.sample(i, 0, False) for i in (0, 1)])
    criterion = SetCriterion(bev_range=bev_range_of(checkpoint.config.bev_range_m))
    fp32 = _gradient(model, criterion, images, projections, targets, None)
    bf16 = _gradient(model, criterion, images, projections, targets, torch.bfloat16)
    # measured: norm ratio 1.00, cosine 0.94-0.97 (before the fix: ratio 524-1,600, cosine -0.13)
    assert float(bf16.norm() / fp32.norm()) == pytest.approx(1.0, abs=0.25)
    assert float(torch.nn.functional.cosine_similarity(fp32, bf16, 0)) > 0.75


def test_points_and_logits_are_float32_under_autocast(one_thread):
    checkpoint = read_checkpoint(SHIPPED)
    model = build_model(checkpoint.config)
    load_state(model, checkpoint.state_dict)
    model.eval()
    dataset = BagDataset([SAMPLE_BAG], checkpoint.config)
    images, projections, _ = collate([dataset.sample(0, 0, False)])
    with torch.inference_mode(), torch.autocast('cpu', dtype=torch.bfloat16):
        output = model(images, projections)
    assert output.pred_points.dtype == torch.float32
    assert output.pred_logits.dtype == torch.float32
    # a line's consecutive points stay apart (bf16 rounds them together near the BEV centre)
    steps = (output.pred_points[..., 1:, :] - output.pred_points[..., :-1, :]).norm(dim=-1)
    assert float((steps == 0).float().mean()) < 0.01
