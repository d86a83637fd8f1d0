"""ONNX export parity: onnxruntime on the exported file against PyTorch (raw outputs).

The rig is a graph input, so the parity is also checked on a rig other than the tracing one.
Tolerance: max |difference| <= 1e-4 on logits and normalised points (fp32 both sides; measured
around 1e-6).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from model_helpers import random_images, ring_rig, tiny_config
from test_fast_path import lite_config, trained_looking

from insmapper_ros.errors import ConfigError
from insmapper_ros.model.checkpoint import save_checkpoint
from insmapper_ros.model.onnx_export import (
    OPSET,
    RawOutputs,
    example_inputs,
    export_onnx,
    main,
    run_onnx,
)
from insmapper_ros.model.preprocess import preprocess_frame

pytest.importorskip('onnxruntime')
TOLERANCE = 1e-4


def torch_outputs(model, inputs):
    with torch.no_grad():
        logits, points = RawOutputs(model.eval())(*inputs)
    return logits.numpy(), points.numpy()


@pytest.mark.parametrize('config', [tiny_config(), lite_config(),
                                    tiny_config(self_attention='across_instances')],
                         ids=['resnet', 'lite', 'across_instances'])
def test_onnxruntime_matches_pytorch(config, tmp_path):
    model = trained_looking(config)
    path = export_onnx(model, tmp_path / 'model.onnx')
    # a rig the trace never saw (wider images, other focal length, shifted cameras)
    ks, ts = ring_rig(6, width=200, height=100, focal=80.0)
    ts[:, :3, 3] += [0.3, -0.2, 0.1]
    images, projections = preprocess_frame(random_images(6, width=200, height=100, seed=5), ks,
                                           ts, config.input)
    for inputs in (example_inputs(model, seed=2), (images[None], projections[None])):
        expected = torch_outputs(model, inputs)
        got = run_onnx(path, inputs)
        for a, b in zip(got, expected, strict=True):
            assert a.shape == b.shape
            assert np.abs(a - b).max() <= TOLERANCE
    # the outputs depend on the rig input (it is not baked in)
    other = run_onnx(path, (images[None], example_inputs(model)[1]))
    assert np.abs(other[1] - got[1]).max() > 10 * TOLERANCE


def test_export_refuses_an_old_opset(tmp_path):
    with pytest.raises(ConfigError, match='opset = 16'):
        export_onnx(trained_looking(tiny_config()), tmp_path / 'm.onnx', opset=OPSET - 1)


def test_cli_exports_and_prints_the_parity(tmp_path, capsys):
    checkpoint = tmp_path / 'm.safetensors'
    save_checkpoint(trained_looking(tiny_config()), checkpoint)
    assert main([str(checkpoint), '--out', str(tmp_path / 'out' / 'm.onnx')]) == 0
    printed = capsys.readouterr().out
    assert f'opset {OPSET}' in printed and 'max |difference|' in printed
    assert (tmp_path / 'out' / 'm.onnx').stat().st_size > 100_000
    assert main([str(tmp_path / 'missing.safetensors'), '--out', str(tmp_path / 'x.onnx')]) == 1
