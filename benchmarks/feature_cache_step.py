"""Forward + backward time of a training step with and without the frozen-feature cache.

``small_lite``, batch 2, bf16 autocast, one thread: the full network (backbone trained) against
the network on a cached backbone output (``train.feature_cache``: the backbone neither runs nor
back-propagates), interleaved in one process so that a shared machine slows both alike. Data
loading, matching and the optimizer step are not included (``benchmarks/eight_frame.py --set
feature_cache=4`` times whole steps).

    python benchmarks/feature_cache_step.py [--repeats 6]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch

from insmapper_ros.model import build_model, preset


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=6)
    args = parser.parse_args(argv)
    if args.repeats < 2:
        parser.error(f'--repeats {args.repeats}: need at least 2 (the first is a warm-up)')
    torch.set_num_threads(1)
    torch.manual_seed(0)
    config = preset('small_lite')
    model = build_model(config).train()
    height, width = config.input.height, config.input.width
    images = torch.randn(2, 6, 3, height, width)
    projections = torch.eye(4).repeat(2, 6, 1, 1)
    projections[..., 0, 0] = projections[..., 1, 1] = 100.0
    with torch.no_grad(), torch.autocast('cpu', dtype=torch.bfloat16):
        flat = model.backbone(images.flatten(0, 1))
    cached_features = flat.view(2, 6, *flat.shape[1:])

    def step(cached: bool) -> float:
        start = time.perf_counter()
        with torch.autocast('cpu', dtype=torch.bfloat16):
            out = model(images, projections,
                        backbone_features=cached_features if cached else None)
        (out.pred_points.float().sum() + out.pred_logits.float().sum()).backward()
        model.zero_grad(set_to_none=True)
        return time.perf_counter() - start

    times: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(args.repeats):
        for cached in (False, True):
            times[cached].append(step(cached))
    full, cached = (statistics.median(times[c][1:]) for c in (False, True))  # first: warm-up
    print(f'small_lite batch 2 bf16, forward + backward: backbone trained {full:.2f} s, '
          f'cached backbone output {cached:.2f} s, ratio {cached / full:.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
