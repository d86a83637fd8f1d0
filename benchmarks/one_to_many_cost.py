"""Train-step cost of the one-to-many queries: seconds per step for each k (synthetic batch).

One step = forward in training mode, one-to-one losses, ``o2m.*`` losses against k-times
repeated GT, backward, AdamW step; the same computation as ``Trainer.train_step`` without the
data loading. Inputs are random images, a synthetic ring rig and ``--gt`` random polyline GT
instances (2 orderings each), so no bags are needed::

    python benchmarks/one_to_many_cost.py --config small --groups 0 2 6 --steps 3 --threads 1
"""

from __future__ import annotations

import argparse
import resource
import sys
import time


def _targets(num_gt: int, num_points: int, seed: int):
    import torch

    from insmapper_ros.training.targets import Targets

    gen = torch.Generator().manual_seed(seed)
    start = torch.rand(num_gt, 1, 2, generator=gen) * 0.8 + 0.1
    step = (torch.rand(num_gt, 1, 2, generator=gen) - 0.5) * 0.02
    forward = (start + step * torch.arange(num_points)[None, :, None]).clamp(0, 1)
    points = torch.zeros(num_gt, 19, num_points, 2)
    points[:, 0], points[:, 1] = forward, forward.flip(1)
    valid = torch.zeros(num_gt, 19, dtype=torch.bool)
    valid[:, :2] = True
    return Targets(torch.randint(0, 4, (num_gt,), generator=gen), points, valid)


def _train_step(model, optimizer, criterion, many, images, projections, targets) -> None:
    """Forward, one-to-one and one-to-many losses, backward, optimiser step."""
    output = model(images, projections)
    total = criterion(output, targets)['loss']
    if many is not None:
        total = total + many(output, targets)['o2m.loss']
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    optimizer.step()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--config', default='small', help='preset, model or training YAML')
    parser.add_argument('--groups', nargs='+', type=int, default=[0, 2, 6], help='values of k')
    parser.add_argument('--batch-size', type=int, default=1)
    parser.add_argument('--gt', type=int, default=20, help='GT instances per sample')
    parser.add_argument('--steps', type=int, default=3, help='timed steps per k')
    parser.add_argument('--warmup', type=int, default=1, help='untimed steps first')
    parser.add_argument('--threads', type=int, default=1, help='torch CPU threads')
    parser.add_argument('--device', default='cpu')
    args = parser.parse_args(argv)

    import numpy as np
    import torch

    from insmapper_ros.model.config import AuxConfig
    from insmapper_ros.model.insmapper import build_model
    from insmapper_ros.model.postprocess import bev_range_of
    from insmapper_ros.training.config import load_train_config
    from insmapper_ros.training.losses import SetCriterion
    from insmapper_ros.training.one_to_many import OneToManyCriterion

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    base, _ = load_train_config(args.config)
    cfg = base.input
    gen = torch.Generator().manual_seed(0)
    images = torch.randn(args.batch_size, cfg.num_cameras, 3, cfg.height, cfg.width,
                         generator=gen).to(device)
    # cameras on a ring looking outwards, focal = width / 2, principal point at the centre
    projections = []
    for i in range(cfg.num_cameras):
        yaw = 2 * np.pi * i / cfg.num_cameras
        c, s = np.cos(yaw), np.sin(yaw)
        optical_from_base = np.array([[s, -c, 0, 0], [0, 0, -1, 1.6], [c, s, 0, 0],
                                      [0, 0, 0, 1.0]])
        k = np.array([[cfg.width / 2, 0, cfg.width / 2, 0], [0, cfg.width / 2, cfg.height / 2,
                      0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        projections.append(k @ optical_from_base)
    projections = torch.as_tensor(np.stack(projections), dtype=torch.float32)
    projections = projections[None].expand(args.batch_size, -1, -1, -1).to(device)
    targets = [_targets(args.gt, base.queries.num_points, b) for b in range(args.batch_size)]
    baseline = None
    for groups in args.groups:
        config = base.replace(aux=AuxConfig(one_to_many_groups=groups,
                                            bev_seg_classes=base.aux.bev_seg_classes))
        torch.manual_seed(0)
        model = build_model(config).to(device).train()
        optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
        criterion = SetCriterion(bev_range=bev_range_of(config.bev_range_m))
        many = OneToManyCriterion(criterion, groups, 1.0) if groups else None

        parts = (model, optimizer, criterion, many, images, projections, targets)
        for _ in range(args.warmup):
            _train_step(*parts)
        if device.type == 'cuda':
            torch.cuda.synchronize()
        start = time.perf_counter()
        for _ in range(args.steps):
            _train_step(*parts)
        if device.type == 'cuda':
            torch.cuda.synchronize()
        seconds = (time.perf_counter() - start) / args.steps
        baseline = seconds if baseline is None else baseline
        rss_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        print(f'{config.preset} {cfg.height}x{cfg.width} batch {args.batch_size} k {groups} '
              f'({groups * config.queries.num_instances} extra instances) on {device} '
              f'({args.threads} threads): {seconds:.3f} s/step, x{seconds / baseline:.2f} of '
              f'the first k, peak RSS so far {rss_gib:.2f} GiB', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
