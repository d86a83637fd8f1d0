"""``insmapper make-worlds``: render procedural (or Argoverse 2) worlds straight to bags.

Each world becomes one bag directory in the converted-scene layout
(:mod:`insmapper_ros.bags.layout`): for every keyframe pose of the world, ``/tf``
``map -> base_link``, one JPEG and one camera_info per camera of the nuScenes rig (all stamped
with the pose's time, so a frame is perfectly synchronised) and the ground truth
(``/ground_truth/map_elements``, un-resampled polylines as the nuScenes converter writes them).
``/tf_static`` holds the rig once.

Seeds (the split is a convention of this project, documented in docs/training.md):

============  ==================  =====================================
split         seeds               use
============  ==================  =====================================
train         0 - 99999           ``--seeds 0:200`` etc.
val           100000 - 100009     validation during training
test          200000 and up       held-out test scenes, never trained on
============  ==================  =====================================

Rendering is deterministic: the scene materials come from the world seed, each frame's lighting
from the seed and the pose index (:meth:`Renderer.render_world_frame`), so the same command
writes the same images.

``--av2-log DIR`` renders the real Argoverse 2 map and trajectory of one log instead, through
the same nuScenes rig (the model is trained on that rig), with the log's ground-height surface.

``--depth`` also writes every camera's rendered depth (``/cameras/<cam>/depth``, min-pooled over
``--depth-block`` pixel blocks, 16-bit PNG in millimetres; :mod:`insmapper_ros.bags.layout`) for
the training-only depth supervision (``aux.depth_weight``); the images are the same as without.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from insmapper_ros.errors import ConfigError, DataError

TRAIN_SEEDS = range(0, 100_000)
VAL_SEEDS = range(100_000, 100_010)
TEST_SEED_START = 200_000
DEFAULT_DEPTH_BLOCK = 8  # 1/8 of 704 x 396: 88 x 50, 15 % of the JPEGs' bytes


def parse_seeds(text: str) -> list[int]:
    """``'0:200'`` (half-open range), ``'5'`` or ``'1,4,9'`` (also mixed: ``'0:3,10'``).

    Raises:
        ConfigError: naming the part that is not a seed or a non-empty range of seeds >= 0.
    """
    seeds: list[int] = []
    for part in text.split(','):
        part = part.strip()
        try:
            if ':' in part:
                lo, hi = (int(v) for v in part.split(':', 1))
                if hi <= lo:
                    raise ValueError('empty range')
                seeds.extend(range(lo, hi))
            else:
                seeds.append(int(part))
        except ValueError as err:
            raise ConfigError(f'seeds: {part!r} is not a seed or a range A:B ({err})') from err
    if min(seeds) < 0:
        raise ConfigError(f'seeds must be >= 0, got {min(seeds)}')
    return seeds


def write_world_bag(world, out_bag: Path, seed: int, jpeg_quality: int = 90,
                    overwrite: bool = False,
                    progress: Callable[[int], None] | None = None,
                    depth_block: int | None = None) -> int:
    """Render every pose of ``world`` through its rig and write one bag.

    Args:
        world: a :class:`~insmapper_ros.world.World`; its rig is the rendered rig.
        out_bag: bag directory to create.
        seed: render (scene material) seed.
        jpeg_quality: JPEG quality 1-100.
        overwrite: replace an existing bag.
        progress: called with 1 after each frame.
        depth_block: also write each camera's depth, pooled over blocks of this many pixels
            (:meth:`SceneBagWriter.depth`); None: no depth.

    Returns:
        The number of frames written.

    Raises:
        DataError: when the bag exists and ``overwrite`` is False.
    """
    from insmapper_ros.bags import BagWriter
    from insmapper_ros.bags.layout import SceneBagWriter
    from insmapper_ros.data.ground_truth import GroundTruthBuilder
    from insmapper_ros.render.renderer import Renderer
    from msg_conversions.image import encode_rgb

    renderer = Renderer(world.rig)
    gt_builder = GroundTruthBuilder(world.vector_map)
    if out_bag.exists() and not overwrite:
        raise DataError(f'bag {str(out_bag)!r} already exists (pass --overwrite)')
    # The writer is atomic: it writes under a hidden temporary name and renames the finished
    # bag into place, so an interrupted run leaves no half bag that a later training run would
    # take for a whole one (and the .mcap inside carries the final name).
    with BagWriter(out_bag, overwrite=overwrite, atomic=True) as writer:
        layout = SceneBagWriter(writer, world.rig.camera_names, ground_truth=True,
                                depth=depth_block is not None)
        layout.static_tf(world.rig, world.poses[0].stamp_ns)
        for index, pose in enumerate(world.poses):
            stamp = pose.stamp_ns
            layout.pose(stamp, pose.map_from_base)
            layout.ground_truth(stamp, gt_builder.build(pose.map_from_base, n_points=None))
            if depth_block is None:
                images = renderer.render_world_frame(world, index, seed)
                depths = [None] * len(images)
            else:
                images, depths = renderer.render_world_frame_with_depth(world, index, seed)
            for camera, rgb, depth in zip(world.rig.cameras, images, depths, strict=True):
                layout.camera_info(camera, stamp)
                layout.image(camera.name, stamp, encode_rgb(rgb, 'jpeg', jpeg_quality))
                if depth is not None:
                    layout.depth(camera.name, stamp, depth, depth_block)
            if progress is not None:
                progress(1)
    return len(world.poses)


def _procedural_job(args: tuple) -> tuple[str, int, float]:
    seed, out, poses, interval_s, width, height, quality, overwrite, depth_block = args
    from insmapper_ros.data.builtin_rigs import nuscenes_rig
    from insmapper_ros.worlds.procedural import generate_world

    start = time.perf_counter()
    world = generate_world(seed, nuscenes_rig(width, height), num_poses=poses,
                           interval_s=interval_s)
    bag = Path(out) / world.name
    if bag.exists() and not overwrite:
        return str(bag), 0, 0.0
    frames = write_world_bag(world, bag, seed, quality, overwrite=True, depth_block=depth_block)
    return str(bag), frames, time.perf_counter() - start


def build_parser() -> argparse.ArgumentParser:
    """Command-line options of ``insmapper make-worlds``."""
    parser = argparse.ArgumentParser(
        prog='insmapper make-worlds',
        description='Render procedural worlds (or one Argoverse 2 log) through the nuScenes rig '
                    'to MCAP bags with ground truth, one bag per world. Seed convention: train '
                    '0-99999, val 100000-100009, held-out test 200000+.')
    parser.add_argument('--seeds', default='0:10',
                        help="world seeds: 'A:B' (half-open), 'N' or a comma list (0:10)")
    parser.add_argument('--av2-log', type=Path, default=None,
                        help='render this Argoverse 2 log folder instead of procedural worlds')
    parser.add_argument('--out', required=True, type=Path,
                        help='output folder; each world becomes <out>/<world name>/')
    parser.add_argument('--poses', type=int, default=40, help='keyframe poses per world (40)')
    parser.add_argument('--interval-s', type=float, default=0.5,
                        help='seconds between poses (0.5, the nuScenes keyframe rate)')
    parser.add_argument('--width', type=int, default=704, help='rendered image width (704)')
    parser.add_argument('--height', type=int, default=396, help='rendered image height (396)')
    parser.add_argument('--jpeg-quality', type=int, default=90, help='JPEG quality (90)')
    parser.add_argument('--depth', action='store_true',
                        help='also write each camera\'s rendered depth (/cameras/<cam>/depth), '
                             'for training with aux.depth_weight')
    parser.add_argument('--depth-block', type=int, default=DEFAULT_DEPTH_BLOCK,
                        help='with --depth: pixels per pooled depth block '
                             f'({DEFAULT_DEPTH_BLOCK})')
    parser.add_argument('--workers', type=int, default=1, help='parallel processes (1)')
    parser.add_argument('--overwrite', action='store_true',
                        help='re-render bags that exist (default: skip them)')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    return parser


def _make_av2(args: argparse.Namespace) -> int:
    from insmapper_ros.data.av2 import load_av2_log
    from insmapper_ros.data.builtin_rigs import nuscenes_rig

    world = load_av2_log(args.av2_log, sample_interval_s=args.interval_s)
    world = dataclasses.replace(world, rig=nuscenes_rig(args.width, args.height),
                                poses=world.poses[:args.poses])
    from tqdm import tqdm

    bag = args.out / f'av2-{world.name}'
    start = time.perf_counter()
    with tqdm(total=len(world.poses), unit='frame', disable=args.quiet, file=sys.stderr) as bar:
        frames = write_world_bag(world, bag, 0, args.jpeg_quality, args.overwrite, bar.update,
                                 args.depth_block if args.depth else None)
    print(f'{bag}: {frames} frames in {time.perf_counter() - start:.1f} s')
    return 0


def main(argv: list[str] | None = None) -> int:
    """Render the worlds; returns the exit status (0 ok, 1 error)."""
    from tqdm import tqdm

    args = build_parser().parse_args(argv)
    try:
        if args.poses < 1 or args.width < 16 or args.height < 16 or args.workers < 1:
            raise ConfigError(f'invalid --poses {args.poses}, --width {args.width}, '
                              f'--height {args.height} or --workers {args.workers}')
        if args.depth_block < 1:
            raise ConfigError(f'--depth-block must be >= 1, got {args.depth_block}')
        args.out.mkdir(parents=True, exist_ok=True)
        if args.av2_log is not None:
            return _make_av2(args)
        seeds = parse_seeds(args.seeds)
        jobs = [(s, str(args.out), args.poses, args.interval_s, args.width, args.height,
                 args.jpeg_quality, args.overwrite, args.depth_block if args.depth else None)
                for s in seeds]
        start = time.perf_counter()
        written = 0
        with tqdm(total=len(jobs), unit='world', disable=args.quiet, file=sys.stderr) as bar:
            if args.workers == 1:
                results = map(_procedural_job, jobs)
            else:
                pool = ProcessPoolExecutor(args.workers)
                results = pool.map(_procedural_job, jobs)
            for bag, frames, _ in results:
                written += frames
                bar.set_postfix_str(Path(bag).name)
                bar.update(1)
            if args.workers > 1:
                pool.shutdown()
    except (ConfigError, DataError) as err:
        print(f'error: {err}', file=sys.stderr)
        return 1
    seconds = time.perf_counter() - start
    print(f'{len(jobs)} worlds, {written} frames rendered in {seconds:.1f} s '
          f'({written / max(seconds, 1e-9):.2f} frames/s) -> {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
