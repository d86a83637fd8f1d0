"""Latency of ``MapPredictor.predict`` on one 6-camera 1600x900 frame, by preset, path, precision.

Reports, per preset, path and precision: median and p90 milliseconds of preprocessing + model
(the time ``MapPredictor.predict`` spends before decoding), the median of decoding alone (top-k
and de-normalisation), the model-only median, parameter counts, and the ratio of the median to
the first variant of the preset. Paths: ``plain`` (``MapPredictor(fast=False)``, the network as
trained), ``fast`` (the default fast path: BatchNorm folded, GKT rig cache, channels-last input;
docs/model.md "Fast path") and ``onnxruntime`` (the ``insmapper export-onnx`` file on
onnxruntime's CPU provider, fp32 only; needs the ``onnx`` extra). The variants of a preset run
interleaved, one frame each in turn, so that they share the machine's load. Weights are random
(seeded) unless ``--checkpoint`` is given: latency does not depend on their values. The 1-minute
load average before and after each preset is printed, because the machine may be shared.
``--parts`` adds, per torch variant, the median milliseconds of the network's parts (backbone,
neck, view transform, decoder with its regression heads, classification heads; forward hooks on
those modules, so the rest of the model time is query preparation and glue).

Examples:
    python benchmarks/model_latency.py --presets small --paths plain fast --precisions fp32 auto \
        --repeats 20 --threads 1
    python benchmarks/model_latency.py --presets small paper_r50 --precisions fp32 bf16
    python benchmarks/model_latency.py --presets small --paths fast onnxruntime --precisions fp32
    python benchmarks/model_latency.py --presets small --input-size 160x288 --threads 1
    python benchmarks/model_latency.py --presets small_lite --paths fast --precisions auto \
        --parts --threads 1
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from insmapper_ros.model.checkpoint import load_model
from insmapper_ros.model.config import PRESETS, preset
from insmapper_ros.model.insmapper import build_model
from insmapper_ros.model.mapper import MapPredictor
from insmapper_ros.model.postprocess import bev_range_of, postprocess
from insmapper_ros.model.preprocess import preprocess_frame

# nuScenes-like rig: yaw of each camera in base_link (degrees), model order
_YAWS_DEG = (0.0, -55.0, 55.0, 180.0, 110.0, -110.0)
_BASE_FROM_OPTICAL_ROT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def nuscenes_like_frame(seed: int = 0) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Six 1600x900 RGB noise images with nuScenes-like K and extrinsics."""
    rng = np.random.default_rng(seed)
    images = [rng.integers(0, 256, (900, 1600, 3), dtype=np.uint8) for _ in _YAWS_DEG]
    ks, ts = [], []
    for yaw_deg in _YAWS_DEG:
        yaw = np.deg2rad(yaw_deg)
        c, s = np.cos(yaw), np.sin(yaw)
        t = np.eye(4)
        t[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ _BASE_FROM_OPTICAL_ROT
        t[:3, 3] = [1.0 + 0.5 * c, 0.5 * s, 1.6]
        focal = 800.0 if yaw_deg == 180.0 else 1266.0
        ks.append(np.array([[focal, 0.0, 800.0], [0.0, focal, 450.0], [0.0, 0.0, 1.0]]))
        ts.append(t)
    return images, np.stack(ks), np.stack(ts)


def _load() -> float:
    return os.getloadavg()[0]


# (label, attribute of InsMapper) of the parts --parts times
PARTS = (('backbone', 'backbone'), ('neck', 'neck'), ('view_transform', 'view_transform'),
         ('decoder', 'decoder'), ('cls_heads', 'cls_heads'))


class PartTimer:
    """Milliseconds spent in the network's parts (:data:`PARTS`) during each frame, by hooks.

    The class-head ``ModuleList`` is not called itself: its heads are timed and summed. CPU
    wall time: on CUDA the kernels run asynchronously, so the parts are only a rough split.
    """

    def __init__(self, network: torch.nn.Module) -> None:
        self.frame: dict[str, float] = {}
        for label, attr in PARTS:
            modules = getattr(network, attr)
            for module in (modules if isinstance(modules, torch.nn.ModuleList) else [modules]):
                module.register_forward_pre_hook(self._start(label))
                module.register_forward_hook(self._stop(label))
        self._began: dict[str, float] = {}

    def _start(self, label: str):
        def hook(module, args):
            self._began[label] = time.perf_counter()
        return hook

    def _stop(self, label: str):
        def hook(module, args, output):
            elapsed = (time.perf_counter() - self._began[label]) * 1e3
            self.frame[label] = self.frame.get(label, 0.0) + elapsed
        return hook

    def take(self) -> dict[str, float]:
        """The last frame's milliseconds by part, and start a new frame."""
        frame, self.frame = self.frame, {}
        return frame


class OnnxRunner:
    """``MapPredictor.predict_raw``'s preprocessing + an exported file on onnxruntime, CPU fp32."""

    def __init__(self, model: torch.nn.Module, threads: int, folder: Path) -> None:
        from insmapper_ros.model.onnx_export import export_onnx, onnx_session

        self.config = model.config
        self.session = onnx_session(export_onnx(model, folder / 'model.onnx'), threads)

    def run(self, frame: tuple) -> tuple[float, float]:
        """(preprocess ms, model ms) of one frame."""
        start = time.perf_counter()
        images, projections = preprocess_frame(*frame, self.config.input)
        feeds = {'images': images[None].numpy(), 'projections': projections[None].numpy()}
        model_start = time.perf_counter()
        self.session.run(None, feeds)
        end = time.perf_counter()
        return (model_start - start) * 1e3, (end - model_start) * 1e3


def measure(name: str, variants: list[tuple[str, str]], device: str, repeats: int, warmup: int,
            input_size: tuple[int, int] | None = None, checkpoint: str | None = None,
            threads: int = 1, parts: bool = False) -> list[dict]:
    """Time one preset's (path, precision) variants interleaved; one result dict per variant.

    With ``parts``, torch variants also get ``parts_ms``: the median milliseconds by part
    (:class:`PartTimer`).
    """
    config = preset(name)
    if input_size is not None:
        config = config.replace(input=dataclasses.replace(config.input, height=input_size[0],
                                                          width=input_size[1]))
    if checkpoint is not None:
        model = load_model(checkpoint)
    else:
        torch.manual_seed(0)
        model = build_model(config)
    frame = nuscenes_like_frame()
    params = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    runners = {}
    with tempfile.TemporaryDirectory() as folder:
        for path, precision in variants:
            if path == 'onnxruntime':
                runners[path, precision] = OnnxRunner(model, threads, Path(folder))
            else:
                runners[path, precision] = MapPredictor(model, device, precision,
                                                        fast=path == 'fast')
    bev_range = bev_range_of(config.bev_range_m)
    times = {key: ([], [], []) for key in runners}  # predict, model, decode ms
    timers = {key: PartTimer(runner.runner) for key, runner in runners.items()
              if parts and isinstance(runner, MapPredictor)}
    part_times = {key: [] for key in timers}
    load_before = _load()
    for i in range(warmup + repeats):
        for key, runner in runners.items():
            if key in timers:  # plain-path variants share one network, so its hooks fire for
                timers[key].take()  # each of them: drop what another variant's frame added
            if isinstance(runner, OnnxRunner):
                pre_ms, model_ms = runner.run(frame)
                decode_ms = float('nan')
            else:
                output = runner.predict_raw(*frame)
                pre_ms, model_ms = runner.last_timing.preprocess_ms, runner.last_timing.model_ms
                start = time.perf_counter()
                postprocess(output, bev_range)
                decode_ms = (time.perf_counter() - start) * 1e3
            frame_parts = timers[key].take() if key in timers else None
            if i >= warmup:
                for store, value in zip(times[key], (pre_ms + model_ms, model_ms, decode_ms),
                                        strict=True):
                    store.append(value)
                if frame_parts is not None:
                    part_times[key].append(frame_parts)
    load_after = _load()
    results = []
    for (path, precision), runner in runners.items():
        predict_ms, model_ms, decode_ms = times[path, precision]
        results.append({
            'preset': name, 'path': path, 'precision': precision,
            'resolved': getattr(runner, 'precision', 'fp32'),
            'device': str(getattr(runner, 'device', 'cpu')),
            'median_ms': float(np.median(predict_ms)),
            'p90_ms': float(np.percentile(predict_ms, 90)),
            'model_median_ms': float(np.median(model_ms)),
            'decode_median_ms': float(np.median(decode_ms)),
            'params_m': params / 1e6, 'trainable_m': trainable / 1e6,
            'load_before': load_before, 'load_after': load_after,
            'parts_ms': {label: float(np.median([f.get(label, 0.0) for f in part_times[
                path, precision]])) for label, _ in PARTS} if (path, precision) in timers
            else None,
        })
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--presets', nargs='+', default=['small'], choices=sorted(PRESETS))
    parser.add_argument('--paths', nargs='+', default=['fast'],
                        choices=['plain', 'fast', 'onnxruntime'],
                        help='inference paths (default: fast); onnxruntime runs fp32 only')
    parser.add_argument('--precisions', nargs='+', default=['fp32'],
                        choices=['auto', 'fp32', 'bf16', 'fp16'])
    parser.add_argument('--checkpoint', default=None,
                        help='weights to time (its preset must be the only --presets entry)')
    parser.add_argument('--device', default='cpu', help='auto, cpu or cuda (default cpu)')
    parser.add_argument('--repeats', type=int, default=20, help='timed frames (default 20)')
    parser.add_argument('--warmup', type=int, default=3, help='untimed frames first')
    parser.add_argument('--threads', type=int, default=None,
                        help='torch.set_num_threads (default: torch default)')
    parser.add_argument('--parts', action='store_true',
                        help='also print median ms by network part (forward hooks)')
    parser.add_argument('--input-size', default=None,
                        help='override the network input as HxW, e.g. 176x320 (for sweeps)')
    args = parser.parse_args()
    input_size = tuple(int(v) for v in args.input_size.split('x')) if args.input_size else None
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    print(f'# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, '
          f'torch {torch.__version__}, threads {torch.get_num_threads()}, '
          f'input 6 x 1600x900 RGB, repeats {args.repeats}, '
          f'network input {args.input_size or "preset"}, '
          f'weights {args.checkpoint or "random"}')
    print('preset     path         precision device  predict_median_ms  predict_p90_ms  '
          'model_median_ms  decode_median_ms  ratio  params_M  trainable_M  '
          'load_1min(before/after)')
    for name in args.presets:
        variants = []
        for path in args.paths:
            for precision in (['fp32'] if path == 'onnxruntime' else args.precisions):
                if precision == 'fp16' and args.device == 'cpu':
                    print(f'{name:10s} {path:12s} fp16      skipped: fp16 needs CUDA '
                          '(MapPredictor refuses it on CPU)')
                    continue
                if (path, precision) not in variants:
                    variants.append((path, precision))
        results = measure(name, variants, args.device, args.repeats, args.warmup, input_size,
                          args.checkpoint, torch.get_num_threads(), args.parts)
        for r in results:
            label = r['precision'] if r['precision'] == r['resolved'] else \
                f'{r["precision"]}>{r["resolved"]}'
            print(f'{r["preset"]:10s} {r["path"]:12s} {label:9s} {r["device"]:7s} '
                  f'{r["median_ms"]:17.1f}  {r["p90_ms"]:14.1f}  {r["model_median_ms"]:15.1f}  '
                  f'{r["decode_median_ms"]:16.2f}  {r["median_ms"] / results[0]["median_ms"]:5.2f}'
                  f'  {r["params_m"]:8.2f}  {r["trainable_m"]:11.2f}'
                  f'  {r["load_before"]:.2f}/{r["load_after"]:.2f}', flush=True)
        for r in results:
            if r['parts_ms'] is not None:
                shares = '  '.join(f'{label} {ms:.1f}' for label, ms in r['parts_ms'].items())
                print(f'{r["preset"]:10s} {r["path"]:12s} {r["precision"]:9s} parts median ms: '
                      f'{shares}', flush=True)


if __name__ == '__main__':
    main()
