"""Converter throughput: nuScenes-format dataroot -> MCAP bag, and bag -> frames, on one thread.

Generates a nuScenes-format dataset from a procedural world (rendered frames at the chosen
size, default the real 1600x900; rendering is not timed), then times:

- ``convert_scene`` (read tables, check every JPEG, write images + camera_info + /tf + ground
  truth), reported as camera images per second and 6-camera frames per second;
- ``read_frames`` over the bag (the trainer / evaluator reader, JPEGs not decoded) and decoding
  every image of it with OpenCV, in frames per second.

With ``--av2 LOG_DIR`` it also times ``convert_av2_log --render`` on a real AV2 log without
images (7 ring cameras at ``--av2-scale``; rendering included, it is the work of that mode).

Usage::

    python benchmarks/converter_throughput.py [--samples 10] [--width 1600 --height 900]
        [--repeats 3] [--sweeps 0] [--av2 ../shared/data/av2/7fab2350-... --av2-scale 0.5]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault('OMP_NUM_THREADS', '1')

import cv2  # noqa: E402

from insmapper_ros.bags import read_frames  # noqa: E402
from insmapper_ros.convert.convert_nuscenes import convert_scene  # noqa: E402
from insmapper_ros.data.builtin_rigs import nuscenes_rig  # noqa: E402
from insmapper_ros.data.nuscenes_source import open_nuscenes  # noqa: E402
from insmapper_ros.data.nuscenes_writer import write_nuscenes  # noqa: E402
from insmapper_ros.render.renderer import Renderer  # noqa: E402
from insmapper_ros.worlds.procedural import generate_world  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--samples', type=int, default=10)
    parser.add_argument('--width', type=int, default=1600)
    parser.add_argument('--height', type=int, default=900)
    parser.add_argument('--sweeps', type=int, default=0, help='camera sweeps per interval')
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--av2', type=Path, default=None, help='AV2 log folder (render mode)')
    parser.add_argument('--av2-scale', type=float, default=0.5)
    args = parser.parse_args()
    cv2.setNumThreads(1)

    rig = nuscenes_rig(args.width, args.height)
    world = generate_world(args.seed, rig, num_poses=args.samples, kind='curved')
    renderer = Renderer(rig)

    def render(map_from_base, camera, seed):
        return renderer.render_camera(world.vector_map, map_from_base, camera.name, seed,
                                      scene_seed=args.seed)

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t = time.perf_counter()
        write_nuscenes(world, root / 'data', render, sweeps_per_sample=args.sweeps,
                       jpeg_quality=90)
        print(f'dataset: {args.samples} samples, {args.width}x{args.height}, sweeps '
              f'{args.sweeps}, written in {time.perf_counter() - t:.1f} s (not timed below)')
        nusc = open_nuscenes(root / 'data', 'v1.0-mini')
        best = None
        for r in range(args.repeats):
            summary = convert_scene(nusc, 'scene-0001', root / f'bag{r}',
                                    sweeps=args.sweeps > 0)
            best = summary if best is None or summary.seconds < best.seconds else best
        size_mb = sum(p.stat().st_size for p in best.bag.iterdir()) / 1e6
        print(f'convert_scene: {best.images} images in {best.seconds:.2f} s (best of '
              f'{args.repeats}): {best.images / best.seconds:.1f} images/s, '
              f'{best.images / 6 / best.seconds:.1f} six-camera frames/s; bag {size_mb:.1f} MB')

        t = time.perf_counter()
        frames = list(read_frames(best.bag))
        read_s = time.perf_counter() - t
        t = time.perf_counter()
        for frame in frames:
            for camera in frame.images:
                frame.rgb(camera)
        decode_s = time.perf_counter() - t
        print(f'read_frames: {len(frames)} frames in {read_s:.2f} s: '
              f'{len(frames) / read_s:.1f} frames/s (JPEGs not decoded)')
        print(f'decode all images: {decode_s:.2f} s: {len(frames) / decode_s:.1f} frames/s')
        if args.av2 is not None:
            from insmapper_ros.convert.convert_av2 import convert_av2_log

            summary = convert_av2_log(args.av2, root / 'av2', render=True, scale=args.av2_scale,
                                      max_samples=args.samples)
            print(f'convert_av2_log --render (scale {args.av2_scale}): {summary.images} images '
                  f'in {summary.seconds:.2f} s: {summary.images / summary.seconds:.1f} images/s, '
                  f'{summary.samples / summary.seconds:.2f} seven-camera frames/s')


if __name__ == '__main__':
    main()
