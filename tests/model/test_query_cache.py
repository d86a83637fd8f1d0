"""The inference query cache (insmapper_ros/model/insmapper.py "Query cache").

The one-to-one queries' positional part, fused content and reference points depend on the
weights alone; in eval mode without autograd they are computed once and reused until those
weights, the dtype or the autocast state change.
"""

from __future__ import annotations

import torch
from model_helpers import random_images, ring_rig, tiny_config

from insmapper_ros.model.insmapper import build_model
from insmapper_ros.model.preprocess import preprocess_frame


def _inputs(config, batch=1):
    ks, ts = ring_rig(6)
    images, projections = preprocess_frame(random_images(6), ks, ts, config.input)
    return (images[None].expand(batch, -1, -1, -1, -1),
            projections[None].expand(batch, -1, -1, -1))


def _counting_fusion(model):
    calls = []
    model.fusion.register_forward_hook(lambda *_: calls.append(1))
    return calls


def test_queries_are_computed_once_and_equal_the_uncached_path():
    torch.manual_seed(0)
    config = tiny_config(fusion='attention')
    model = build_model(config).eval()
    calls = _counting_fusion(model)
    images, projections = _inputs(config)
    uncached = model(images, projections)  # autograd on: recomputed every call
    model(images, projections)
    assert len(calls) == 2
    with torch.inference_mode():
        first = model(images, projections)
        second = model(images, projections)
        double = model(*_inputs(config, batch=2))  # the batch-1 cache, expanded
    assert len(calls) == 3
    for out in (first, second):
        torch.testing.assert_close(out.pred_points, uncached.pred_points.detach(), atol=1e-5,
                                   rtol=0)
        torch.testing.assert_close(out.pred_logits, uncached.pred_logits.detach(), atol=1e-5,
                                   rtol=0)
    torch.testing.assert_close(double.pred_points[1], first.pred_points[0], atol=1e-5, rtol=0)


def test_cache_follows_weight_dtype_and_autocast_changes():
    torch.manual_seed(0)
    config = tiny_config(fusion='attention')
    model = build_model(config).eval()
    calls = _counting_fusion(model)
    images, projections = _inputs(config)
    with torch.inference_mode():
        model(images, projections)
    with torch.no_grad():
        model.fusion.attn.out_proj.bias.add_(0.5)  # an in-place update (an optimizer step)
        moved = model(images, projections)
    with torch.no_grad():  # a new parameter object (load_state_dict of another model)
        model.reference_points.weight = torch.nn.Parameter(
            model.reference_points.weight + 0.1, requires_grad=False)
        reloaded = model(images, projections)
    assert len(calls) == 3
    expected_moved, expected_reloaded = moved, reloaded
    model._query_cache = None  # recompute from scratch: the same values
    with torch.no_grad():
        torch.testing.assert_close(model(images, projections).pred_points,
                                   expected_reloaded.pred_points)
    assert not torch.allclose(expected_moved.pred_points, expected_reloaded.pred_points)
    with torch.inference_mode(), torch.autocast('cpu', dtype=torch.bfloat16):
        model(images, projections)
        model(images, projections)
    assert len(calls) == 5  # autocast on: recomputed once, then cached


def test_training_mode_never_uses_the_cache():
    torch.manual_seed(0)
    config = tiny_config(fusion='attention')
    model = build_model(config).train()
    calls = _counting_fusion(model)
    images, projections = _inputs(config)
    with torch.no_grad():
        model(images, projections)
        model(images, projections)
    assert len(calls) == 2 and model._query_cache is None
