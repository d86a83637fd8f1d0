"""Ground-truth and world-generation speed, and instance counts per class, on one CPU thread.

Generates procedural worlds (and loads the real Argoverse 2 logs when the shared folder is
there), builds the ground truth of every pose with :class:`GroundTruthBuilder`, and prints the
measured world generation time, milliseconds per frame of ground truth, and the mean number of
instances per frame for each class.

Example::

    python benchmarks/ground_truth_speed.py --seeds 20 --av2 ../shared/data/av2
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time
from pathlib import Path

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

from insmapper_ros.data.builtin_rigs import nuscenes_rig  # noqa: E402
from insmapper_ros.data.ground_truth import GroundTruthBuilder  # noqa: E402
from insmapper_ros.map_element import CLASS_NAMES  # noqa: E402
from insmapper_ros.worlds.procedural import generate_world  # noqa: E402


def measure(worlds) -> tuple[float, int, collections.Counter]:
    seconds, frames, counts = 0.0, 0, collections.Counter()
    for world in worlds:
        builder = GroundTruthBuilder(world.vector_map)
        for pose in world.poses:
            start = time.perf_counter()
            elements = builder.build(pose.map_from_base, n_points=20)
            seconds += time.perf_counter() - start
            frames += 1
            counts.update(e.class_name for e in elements)
    return seconds, frames, counts


def report(label: str, seconds: float, frames: int, counts: collections.Counter) -> None:
    per_class = ', '.join(f'{name} {counts[name] / max(frames, 1):.2f}' for name in CLASS_NAMES)
    print(f'{label}: {frames} frames, ground truth {1e3 * seconds / max(frames, 1):.2f} ms/frame; '
          f'instances per frame: {per_class}')


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', type=int, default=20, help='procedural worlds (20)')
    parser.add_argument('--poses', type=int, default=40, help='poses per world (40)')
    parser.add_argument('--av2', type=Path, default=None,
                        help='folder of Argoverse 2 logs (e.g. ../shared/data/av2)')
    args = parser.parse_args(argv)
    rig = nuscenes_rig()
    start = time.perf_counter()
    worlds = [generate_world(seed, rig, num_poses=args.poses) for seed in range(args.seeds)]
    gen = time.perf_counter() - start
    print(f'generate_world: {1e3 * gen / max(args.seeds, 1):.1f} ms/world '
          f'({args.seeds} worlds x {args.poses} poses)')
    kinds = collections.Counter(w.name.rsplit('-', 1)[-1] for w in worlds)
    print('kinds: ' + ', '.join(f'{k} {v}' for k, v in sorted(kinds.items())))
    report('procedural', *measure(worlds))
    if args.av2 is not None:
        from insmapper_ros.data.av2 import load_av2_log

        for log in sorted(p for p in args.av2.iterdir() if p.is_dir()):
            start = time.perf_counter()
            world = load_av2_log(log)
            load = time.perf_counter() - start
            seconds, frames, counts = measure([world])
            report(f'av2 {log.name[:8]} (load {load:.2f} s)', seconds, frames, counts)
    return 0


if __name__ == '__main__':
    sys.exit(main())
