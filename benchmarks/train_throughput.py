"""Training throughput of a model config: samples/s of full optimiser steps (data included).

Builds a :class:`~insmapper_ros.training.trainer.Trainer` on the given bags (or on procedural
frames rendered into a temporary folder when none are given), runs ``--warmup`` steps, then
times ``--steps`` steps and prints the measured numbers, one line per batch size::

    python benchmarks/train_throughput.py --config small --batch-sizes 1 2 --threads 2
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--config', default='small', help='preset, model or training YAML')
    parser.add_argument('--bags', nargs='*', type=Path, default=[], help='bags or folders')
    parser.add_argument('--batch-sizes', nargs='+', type=int, default=[1, 2])
    parser.add_argument('--steps', type=int, default=5, help='timed steps per batch size')
    parser.add_argument('--warmup', type=int, default=1, help='untimed steps first')
    parser.add_argument('--threads', type=int, default=1, help='torch CPU threads')
    parser.add_argument('--device', default='auto')
    parser.add_argument('--height', type=int, default=396, help='rendered height (no bags)')
    parser.add_argument('--width', type=int, default=704, help='rendered width (no bags)')
    args = parser.parse_args(argv)

    import torch

    from insmapper_ros.bags import expand_bags
    from insmapper_ros.training.config import load_train_config
    from insmapper_ros.training.dataset import BagDataset
    from insmapper_ros.training.distributed import init_distributed
    from insmapper_ros.training.trainer import Trainer

    torch.set_num_threads(args.threads)
    model_config, train_config = load_train_config(args.config)
    with tempfile.TemporaryDirectory() as tmp:
        bags = expand_bags(args.bags) if args.bags else None
        if bags is None:
            from insmapper_ros.convert.make_worlds import main as make_worlds

            make_worlds(['--seeds', '0:2', '--poses', '4', '--out', f'{tmp}/worlds', '--quiet',
                         '--width', str(args.width), '--height', str(args.height)])
            bags = expand_bags([Path(tmp) / 'worlds'])
        start = time.perf_counter()
        dataset = BagDataset(bags, model_config, Path(tmp) / 'cache')
        print(f'decode + cache {len(dataset)} frames: {time.perf_counter() - start:.2f} s '
              f'({dataset.decoded_images} images)')
        info = init_distributed(args.device)
        for batch in args.batch_sizes:
            config = train_config.replace(batch_size=batch, max_steps=10_000,
                                          checkpoint_every=10_000, log_every=10_000)
            trainer = Trainer(model_config, config, dataset, Path(tmp) / f'run{batch}', None,
                              info, show_progress=False)
            for _ in range(args.warmup):
                trainer.train_step()
            if info.device.type == 'cuda':
                torch.cuda.synchronize()
            start = time.perf_counter()
            for _ in range(args.steps):
                trainer.train_step()
            if info.device.type == 'cuda':
                torch.cuda.synchronize()
            seconds = (time.perf_counter() - start) / args.steps
            print(f'{model_config.preset} {model_config.input.height}x'
                  f'{model_config.input.width} batch {batch} on {info.device} '
                  f'({args.threads} threads): {seconds:.3f} s/step, '
                  f'{batch / seconds:.2f} samples/s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
