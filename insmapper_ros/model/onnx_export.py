"""ONNX export of the network (``insmapper export-onnx CHECKPOINT --out model.onnx``).

The file holds the network from normalised images to raw outputs; preprocessing (resize, pad,
ImageNet normalisation, the projections) and decoding stay outside, as
:func:`~insmapper_ros.model.preprocess.preprocess_frame` and
:func:`~insmapper_ros.model.postprocess.postprocess` do them. docs/model.md "Fast path"
describes it for deployment (TensorRT included).

Graph:
    inputs: ``images`` (1, N, 3, H, W) float32 normalised and padded to the config's input,
    ``projections`` (1, N, 4, 4) float32 BEV frame -> input pixels (the rig is an input, not
    baked in: a calibration change needs no new file), and ``can_bus`` (1, 18) float32 for
    models with MapTR's can_bus MLP only.
    outputs: ``logits`` (1, Q, K) and ``points`` (1, Q, P, 2) normalised over the BEV range, the
    last decoder layer's ``pred_logits`` / ``pred_points``.

Export: the TorchScript-tracing exporter (``torch.onnx.export(..., dynamo=False)``) at opset
:data:`OPSET` (GridSample needs 16, LayerNormalization 17), fp32, batch 1, BatchNorm folded
(:func:`~insmapper_ros.model.mapper.inference_model`). The GKT's per-camera selection of the BEV
cells a camera sees becomes ONNX ``NonZero`` / ``Gather`` / ``ScatterND`` on the projections, so
the graph has data-dependent shapes inside (its inputs and outputs are static). The trace runs
on a synthetic outward-looking ring of N cameras at the input size; every camera must see part
of the BEV there, which holds for any rig whose cameras look at the ground around the car.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from insmapper_ros.errors import ConfigError, InsMapperError
from insmapper_ros.model.checkpoint import load_model
from insmapper_ros.model.insmapper import InsMapper
from insmapper_ros.model.mapper import inference_model
from insmapper_ros.model.preprocess import projection_matrices

OPSET = 17
INPUT_NAMES = ('images', 'projections', 'can_bus')
OUTPUT_NAMES = ('logits', 'points')
# optical (z forward, x right, y down) -> base_link (x forward, y left, z up)
_BASE_FROM_OPTICAL_ROT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


class RawOutputs(nn.Module):
    """The network as the ONNX graph sees it: tensors in, (logits, points) out.

    Args:
        model: the network (eval mode).
    """

    def __init__(self, model: InsMapper) -> None:
        super().__init__()
        self.model = model

    def forward(self, images: torch.Tensor, projections: torch.Tensor,
                can_bus: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(1, N, 3, H, W), (1, N, 4, 4)[, (1, 18)] -> (1, Q, K) logits, (1, Q, P, 2) points."""
        output = self.model(images, projections, can_bus)
        return output.pred_logits, output.pred_points


def example_inputs(model: InsMapper, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Tracing inputs: noise images and a ring of N outward-looking cameras at the input size.

    Returns:
        (images, projections) or (images, projections, can_bus) as the graph takes them.
    """
    cfg = model.config.input
    height, width = (cfg.height, cfg.width) if cfg.resize != 'fixed_scale' else (
        -(-round(900 * cfg.scale) // cfg.pad_divisor) * cfg.pad_divisor,
        -(-round(1600 * cfg.scale) // cfg.pad_divisor) * cfg.pad_divisor)
    ks, ts = [], []
    for i in range(cfg.num_cameras):
        yaw = 2.0 * np.pi * i / cfg.num_cameras
        c, s = np.cos(yaw), np.sin(yaw)
        t = np.eye(4)
        t[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ _BASE_FROM_OPTICAL_ROT
        t[:3, 3] = [c, s, 1.6]
        focal = 0.8 * width
        ks.append(np.array([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]]))
        ts.append(t)
    projections = torch.from_numpy(projection_matrices(np.stack(ks), np.stack(ts))).float()
    generator = torch.Generator().manual_seed(seed)
    images = torch.randn(1, cfg.num_cameras, 3, height, width, generator=generator)
    inputs = (images, projections[None])
    if model.config.view_transform.can_bus:
        inputs += (torch.zeros(1, 18),)
    return inputs


def export_onnx(model: InsMapper, out: str | Path, opset: int = OPSET) -> Path:
    """Write ``model`` as ONNX (module docstring); returns the path.

    Args:
        model: the network; it is not changed (a folded eval copy is exported).
        out: the ``.onnx`` file to write (its folder is created).
        opset: ONNX opset, at least 17.

    Raises:
        ConfigError: for an opset below 17.
    """
    if opset < OPSET:
        raise ConfigError(f'opset = {opset} is too old: GridSample and LayerNormalization need '
                          f'{OPSET} or later')
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    wrapper = RawOutputs(inference_model(model.cpu().float())).eval()
    wrapper.model.view_transform.rig_cache = False  # the rig is a graph input
    inputs = example_inputs(model)
    with torch.no_grad(), warnings.catch_warnings():
        # the tracer warns about every Python-side shape decision; the module docstring says
        # which ones matter
        warnings.simplefilter('ignore')
        torch.onnx.export(wrapper, inputs, str(out), dynamo=False, opset_version=opset,
                          input_names=list(INPUT_NAMES[:len(inputs)]),
                          output_names=list(OUTPUT_NAMES))
    return out


def run_onnx(path: str | Path, inputs: tuple[torch.Tensor, ...],
             threads: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Run an exported file with onnxruntime on CPU; returns (logits, points).

    Raises:
        ConfigError: when onnxruntime is not installed.
    """
    session = onnx_session(path, threads)
    feeds = {name: t.numpy() for name, t in zip(INPUT_NAMES, inputs, strict=False)}
    logits, points = session.run(list(OUTPUT_NAMES), feeds)
    return logits, points


def onnx_session(path: str | Path, threads: int = 1):  # -> onnxruntime.InferenceSession
    """An onnxruntime CPU session for an exported file, ``threads`` intra-op threads.

    Raises:
        ConfigError: when onnxruntime is not installed.
    """
    try:
        import onnxruntime
    except ImportError:
        raise ConfigError('onnxruntime is not installed (pip install -e ".[onnx]", or bash '
                          'launch_scripts/setup.sh)') from None
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    return onnxruntime.InferenceSession(str(path), options, providers=['CPUExecutionProvider'])


def build_parser() -> argparse.ArgumentParser:
    """Command-line options."""
    p = argparse.ArgumentParser(prog='insmapper export-onnx',
                                description='Export a checkpoint as ONNX (docs/model.md).')
    p.add_argument('checkpoint', type=Path, help='.safetensors checkpoint')
    p.add_argument('--out', type=Path, required=True, help='.onnx file to write')
    p.add_argument('--opset', type=int, default=OPSET, help='ONNX opset (default %(default)s)')
    p.add_argument('--no-check', action='store_true',
                   help='skip the onnxruntime parity check on the tracing inputs')
    return p


def main(argv: list[str] | None = None) -> int:
    """Export; with onnxruntime installed also print the parity against PyTorch. Returns 0/1."""
    args = build_parser().parse_args(argv)
    try:
        model = load_model(args.checkpoint)
        start = time.monotonic()
        path = export_onnx(model, args.out, args.opset)
        print(f'wrote {path} ({path.stat().st_size / 1e6:.1f} MB, opset {args.opset}, '
              f'{time.monotonic() - start:.0f} s); inputs '
              f'{", ".join(INPUT_NAMES[:2 + model.config.view_transform.can_bus])}, '
              f'outputs {", ".join(OUTPUT_NAMES)}')
        if not args.no_check:
            inputs = example_inputs(model, seed=1)
            with torch.no_grad():
                logits, points = RawOutputs(model.eval())(*inputs)
            ort_logits, ort_points = run_onnx(path, inputs)
            print(f'onnxruntime vs PyTorch, max |difference|: logits '
                  f'{np.abs(ort_logits - logits.numpy()).max():.2e}, points '
                  f'{np.abs(ort_points - points.numpy()).max():.2e}')
    except (InsMapperError, OSError) as err:
        print(f'insmapper export-onnx: {err}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
