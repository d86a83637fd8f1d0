"""Latency of ``Mapper.predict`` for one 6-camera 1600x900 frame, per preset and precision.

Reports, per preset and precision: median and p90 milliseconds of preprocessing + model (the
time ``Mapper.predict`` spends before decoding), the median of decoding alone (top-k and
de-normalisation), the model-only median, and parameter counts. Weights are random (seeded):
latency does not depend on their values. The 1-minute load average before and after each run is
printed, because the machine may be shared.

Examples:
    python benchmarks/model_latency.py --presets small --repeats 20 --threads 2
    python benchmarks/model_latency.py --presets small paper_r50 --precisions fp32 bf16
    python benchmarks/model_latency.py --presets small --input-size 160x288 --threads 1
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time

import numpy as np
import torch

from insmapper_ros.model.config import PRESETS, preset
from insmapper_ros.model.mapper import Mapper
from insmapper_ros.model.postprocess import bev_range_of, postprocess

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


def measure(name: str, precision: str, device: str, repeats: int, warmup: int,
            input_size: tuple[int, int] | None = None) -> dict:
    """Time one preset at one precision; returns the numbers printed in the table."""
    config = preset(name)
    if input_size is not None:
        config = config.replace(input=dataclasses.replace(config.input, height=input_size[0],
                                                          width=input_size[1]))
    mapper = Mapper.from_config(config, device=device, precision=precision)
    frame = nuscenes_like_frame()
    params = sum(p.numel() for p in mapper.model.parameters())
    trainable = sum(p.numel() for p in mapper.model.parameters() if p.requires_grad)
    load_before = _load()
    for _ in range(warmup):
        mapper.predict(*frame)
    predict_ms, model_ms, decode_ms = [], [], []
    bev_range = bev_range_of(mapper.config.bev_range_m)
    for _ in range(repeats):
        output = mapper.predict_raw(*frame)
        timing = mapper.last_timing
        start = time.perf_counter()
        postprocess(output, bev_range)
        decode_ms.append((time.perf_counter() - start) * 1e3)
        predict_ms.append(timing.preprocess_ms + timing.model_ms)
        model_ms.append(timing.model_ms)
    return {
        'preset': name, 'precision': precision, 'device': str(mapper.device),
        'median_ms': float(np.median(predict_ms)), 'p90_ms': float(np.percentile(predict_ms, 90)),
        'model_median_ms': float(np.median(model_ms)),
        'decode_median_ms': float(np.median(decode_ms)),
        'params_m': params / 1e6, 'trainable_m': trainable / 1e6,
        'load_before': load_before, 'load_after': _load(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--presets', nargs='+', default=['small'], choices=sorted(PRESETS))
    parser.add_argument('--precisions', nargs='+', default=['fp32'],
                        choices=['fp32', 'bf16', 'fp16'])
    parser.add_argument('--device', default='cpu', help='auto, cpu or cuda (default cpu)')
    parser.add_argument('--repeats', type=int, default=20, help='timed frames (default 20)')
    parser.add_argument('--warmup', type=int, default=3, help='untimed frames first')
    parser.add_argument('--threads', type=int, default=None,
                        help='torch.set_num_threads (default: torch default)')
    parser.add_argument('--input-size', default=None,
                        help='override the network input as HxW, e.g. 176x320 (for sweeps)')
    args = parser.parse_args()
    input_size = tuple(int(v) for v in args.input_size.split('x')) if args.input_size else None
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    print(f'# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, '
          f'torch {torch.__version__}, threads {torch.get_num_threads()}, '
          f'input 6 x 1600x900 RGB, repeats {args.repeats}, '
          f'network input {args.input_size or "preset"}')
    print('preset     precision device  predict_median_ms  predict_p90_ms  model_median_ms  '
          'decode_median_ms  params_M  trainable_M  load_1min(before/after)')
    for name in args.presets:
        for precision in args.precisions:
            if precision == 'fp16' and args.device == 'cpu':
                print(f'{name:10s} fp16      skipped: fp16 needs CUDA (Mapper refuses it on CPU)')
                continue
            r = measure(name, precision, args.device, args.repeats, args.warmup, input_size)
            print(f'{r["preset"]:10s} {r["precision"]:9s} {r["device"]:7s} '
                  f'{r["median_ms"]:17.1f}  {r["p90_ms"]:14.1f}  {r["model_median_ms"]:15.1f}  '
                  f'{r["decode_median_ms"]:16.2f}  {r["params_m"]:8.2f}  {r["trainable_m"]:11.2f}'
                  f'  {r["load_before"]:.2f}/{r["load_after"]:.2f}', flush=True)


if __name__ == '__main__':
    main()
