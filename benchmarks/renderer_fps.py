"""Renderer throughput: surround frames per second on one CPU thread.

Renders a procedural world through the nuScenes rig (6 cameras) at each requested size and
prints the measured time per frame (all cameras) and frames per second, in two modes:

- ``drive``: consecutive poses of one scene (:meth:`Renderer.render_world_frame`), the way the
  bag and dataset writers use it; the ground texture is reused while the ego stays near.
- ``fresh``: a new scene seed every frame, so the ground texture is redrawn every time (the
  worst case).

Example::

    python benchmarks/renderer_fps.py --sizes 800x450 1600x900 --frames 10
"""

from __future__ import annotations

import argparse
import os
import sys
import time

# One core: pin the thread pools before numpy / OpenCV load.
for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from insmapper_ros.data.builtin_rigs import nuscenes_rig  # noqa: E402
from insmapper_ros.render.renderer import Renderer  # noqa: E402
from insmapper_ros.worlds.procedural import generate_world  # noqa: E402


def parse_size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split('x'))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f'size must look like 800x450, got {text!r}') from err
    return width, height


def measure(renderer: Renderer, world, frames: int, mode: str,
            seed: int) -> tuple[list[float], list[float]]:
    """Wall-clock and process CPU seconds per frame (CPU time is robust to a busy machine)."""
    times, cpu = [], []
    for i in range(frames + 1):  # the first frame warms caches and is not counted
        index = i % len(world.poses)
        start, start_cpu = time.perf_counter(), time.process_time()
        if mode == 'drive':
            images = renderer.render_world_frame(world, index, seed)
        else:
            images = renderer.render(world.vector_map, world.poses[index].map_from_base,
                                     seed=seed + i, scene_seed=seed + i)
        elapsed, elapsed_cpu = time.perf_counter() - start, time.process_time() - start_cpu
        assert len(images) == len(world.rig.cameras)
        if i:
            times.append(elapsed)
            cpu.append(elapsed_cpu)
    return times, cpu


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split('\n\n', 1)[1])
    parser.add_argument('--sizes', nargs='+', type=parse_size, default=[(800, 450), (1600, 900)],
                        help='image sizes WIDTHxHEIGHT (default: 800x450 1600x900)')
    parser.add_argument('--frames', type=int, default=10, help='timed frames per size and mode')
    parser.add_argument('--modes', nargs='+', choices=('drive', 'fresh'),
                        default=['drive', 'fresh'], help='which modes to time')
    parser.add_argument('--seed', type=int, default=3, help='procedural world seed')
    parser.add_argument('--kind', default='junction4', help='procedural world kind')
    parser.add_argument('--threads', type=int, default=1, help='OpenCV threads (default 1)')
    args = parser.parse_args(argv)
    cv2.setNumThreads(args.threads)

    print(f'OpenCV threads {args.threads}, os.cpu_count {os.cpu_count()}, '
          f'load average {os.getloadavg()[0]:.2f}')
    for width, height in args.sizes:
        rig = nuscenes_rig(width, height)
        world = generate_world(args.seed, rig, num_poses=args.frames + 1, kind=args.kind)
        renderer = Renderer(rig)
        for mode in args.modes:
            wall, cpu = (np.array(v) for v in measure(renderer, world, args.frames, mode,
                                                        args.seed))
            print(f'{len(rig.cameras)} cameras {width}x{height} {mode:5s}: wall median '
                  f'{1e3 * np.median(wall):6.1f} ms/frame (min {1e3 * wall.min():6.1f}), '
                  f'CPU median {1e3 * np.median(cpu):6.1f} ms/frame -> '
                  f'{1.0 / np.median(cpu):5.2f} frames/s per core '
                  f'({world.name}, {len(wall)} frames)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
