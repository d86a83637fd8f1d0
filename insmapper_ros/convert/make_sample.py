"""Generate the sample bag: procedural world -> nuScenes-format dataset -> rosbag2 MCAP bag.

Steps (each deterministic, so the same command gives the same bytes on the same software
stack):

1. :func:`insmapper_ros.worlds.procedural.generate_world` with ``--seed`` and the nuScenes rig at
   ``--width`` x ``--height`` (intrinsics scaled from 1600x900), keyframes every 0.5 s (2 Hz).
2. :func:`insmapper_ros.data.nuscenes_writer.write_nuscenes`: JPEG quality ``--quality``; each
   camera rendered by :class:`insmapper_ros.render.renderer.Renderer` at the ego pose of its own
   timestamp (interpolated; nuScenes firing offsets), scene materials fixed by ``--seed``.
3. :func:`insmapper_ros.convert.convert_nuscenes.convert_scene` on the written dataset (the same
   path a real nuScenes dataroot takes), ground truth from the written map expansion.

Stamps are fixed by the procedural world (``BASE_STAMP_NS`` + seed offset), tokens are hashes of
names, JSON and MCAP writing have no clocks in them, so nothing depends on when it runs.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from insmapper_ros.convert.convert_nuscenes import convert_scene
from insmapper_ros.convert.scene_bag import SceneSummary
from insmapper_ros.data.nuscenes_source import open_nuscenes
from insmapper_ros.data.nuscenes_writer import write_nuscenes
from insmapper_ros.errors import DataError

DEFAULT_SEED = 3
DEFAULT_SAMPLES = 40
DEFAULT_SIZE = (800, 450)
DEFAULT_QUALITY = 85
DEFAULT_KIND = 'junction4'
SAMPLE_BAG_NAME = 'sample_nuscenes'


def make_sample(out_bag: Path, dataset_dir: Path, *, seed: int = DEFAULT_SEED,
                num_samples: int = DEFAULT_SAMPLES, width: int = DEFAULT_SIZE[0],
                height: int = DEFAULT_SIZE[1], quality: int = DEFAULT_QUALITY,
                kind: str | None = DEFAULT_KIND, sweeps_per_sample: int = 0,
                overwrite: bool = False, progress=None) -> SceneSummary:
    """Generate world, dataset (in ``dataset_dir``) and bag (``out_bag``); returns the summary.

    Raises:
        ConfigError: for bad generator arguments (kind, counts, sizes).
        DataError: when ``out_bag`` exists and ``overwrite`` is False.
    """
    from insmapper_ros.data.builtin_rigs import nuscenes_rig
    from insmapper_ros.render.renderer import Renderer
    from insmapper_ros.worlds.procedural import generate_world

    if Path(out_bag).exists() and not overwrite:
        raise DataError(f'bag {str(out_bag)!r} already exists (pass overwrite / --overwrite)')
    rig = nuscenes_rig(width, height)
    world = generate_world(seed, rig, num_poses=num_samples, interval_s=0.5, kind=kind)
    render = Renderer(rig).render_fn(world.vector_map, seed, world.ground_height)
    write_nuscenes(world, dataset_dir, render, version='v1.0-mini', location='boston-seaport',
                   sweeps_per_sample=sweeps_per_sample, jpeg_quality=quality, seed=seed,
                   progress=progress)
    nusc = open_nuscenes(dataset_dir, 'v1.0-mini')
    return convert_scene(nusc, 'scene-0001', out_bag, sweeps=sweeps_per_sample > 0,
                         overwrite=overwrite)


def build_parser() -> argparse.ArgumentParser:
    """Command-line options of ``insmapper make-sample``."""
    parser = argparse.ArgumentParser(
        prog='insmapper make-sample',
        description='Generate the sample bag: a procedural world written as a nuScenes-format '
                    'dataset, converted to a rosbag2 MCAP bag. Deterministic: the defaults '
                    'regenerate bags/sample_nuscenes bit for bit.')
    parser.add_argument('--out', type=Path, default=Path('bags') / SAMPLE_BAG_NAME,
                        help='bag directory to write (default bags/sample_nuscenes)')
    parser.add_argument('--dataset', type=Path, default=None,
                        help='keep the nuScenes-format dataset here (default: a temp folder)')
    parser.add_argument('--seed', type=int, default=DEFAULT_SEED, help='world and render seed')
    parser.add_argument('--samples', type=int, default=DEFAULT_SAMPLES,
                        help='keyframe samples at 2 Hz')
    parser.add_argument('--width', type=int, default=DEFAULT_SIZE[0], help='image width')
    parser.add_argument('--height', type=int, default=DEFAULT_SIZE[1], help='image height')
    parser.add_argument('--quality', type=int, default=DEFAULT_QUALITY, help='JPEG quality')
    parser.add_argument('--kind', default=DEFAULT_KIND,
                        help='procedural layout: straight, curved, junction4, junction3')
    parser.add_argument('--sweeps', type=int, default=0,
                        help='camera sweeps between keyframes (0: keyframes only)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing bag')
    parser.add_argument('--check', action='store_true',
                        help='regenerate into a temp folder and compare byte for byte with '
                             '--out instead of writing it (exit 1 on a difference)')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the generator; returns the exit status (0 ok, 1 error)."""
    from tqdm import tqdm

    from insmapper_ros.errors import InsMapperError

    args = build_parser().parse_args(argv)
    tmp = tempfile.mkdtemp(prefix='insmapper-sample-')
    dataset = args.dataset if args.dataset is not None else Path(tmp) / 'dataset'
    out = Path(tmp) / args.out.name if args.check else args.out
    try:
        with tqdm(total=args.samples, unit='sample', disable=args.quiet,
                  file=sys.stderr) as bar:
            summary = make_sample(out, dataset, seed=args.seed, num_samples=args.samples,
                                  width=args.width, height=args.height, quality=args.quality,
                                  kind=args.kind, sweeps_per_sample=args.sweeps,
                                  overwrite=args.overwrite, progress=bar.update)
        if args.check:
            return _compare(out, args.out)
    except InsMapperError as err:
        print(f'error: {err}', file=sys.stderr)
        return 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    size = sum(p.stat().st_size for p in out.iterdir())
    print(f'{out}: {summary.samples} samples, {summary.images} images, '
          f'{size / 1e6:.1f} MB, {summary.seconds:.1f} s to convert')
    return 0


def _compare(regenerated: Path, committed: Path) -> int:
    """0 when both bag folders hold the same files with the same bytes, else 1 (printed)."""
    if not committed.is_dir():
        print(f'error: no bag at {committed} to check against', file=sys.stderr)
        return 1
    names = sorted({p.name for p in regenerated.iterdir()} | {p.name for p in committed.iterdir()})
    differ = [n for n in names if not (regenerated / n).is_file() or not (committed / n).is_file()
              or (regenerated / n).read_bytes() != (committed / n).read_bytes()]
    for name in names:
        print(f'  {"DIFFERS" if name in differ else "same   "}  {committed / name}')
    print('identical' if not differ else f'{len(differ)} file(s) differ')
    return 1 if differ else 0


if __name__ == '__main__':
    sys.exit(main())
