"""nuScenes -> rosbag2 MCAP: one bag per scene in the layout of :mod:`bag_layout`.

Reads a real nuScenes dataroot (any version folder) with nuscenes-devkit
(:mod:`insmapper_ros.data.nuscenes_source`). Per scene it writes, in time order: ``/tf_static``
once at the first stamp; per camera image its JPEG bytes unchanged, its camera_info and the ego
pose at its time on ``/tf``; per keyframe sample the ego pose at the sample (LIDAR_TOP) time and
the ground truth from the map expansion (:mod:`insmapper_ros.data.ground_truth`, clipped
polylines with their own vertices, ``n_points=None``). ``--sweeps`` adds the non-keyframe camera
images (12 Hz instead of 2 Hz).

Bad images: a missing file or a corrupt image (bad JPEG markers, undecodable) is reported,
counted and skipped together with its camera_info; ``--strict`` makes it fatal. A wrong dataroot,
a missing version folder or table, an unknown scene or a missing map expansion is an error
(exit status 1, message on stderr).
"""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Callable
from pathlib import Path

from insmapper_ros.convert.cli import add_bag_output_flags, run_conversions
from insmapper_ros.convert.scene_bag import (
    SceneImage,
    SceneSample,
    SceneSummary,
    file_reader,
    write_scene_bag,
)
from insmapper_ros.data.nuscenes_source import (
    CameraImage,
    find_scene,
    iter_samples,
    iter_sweep_images,
    load_nuscenes_map,
    open_nuscenes,
    scene_location,
)
from insmapper_ros.errors import DataError
from insmapper_ros.rig import Rig


def _scene_image(image: CameraImage) -> SceneImage:
    return SceneImage(image.camera_model, image.stamp_ns, image.map_from_base,
                      file_reader(image.path), str(image.path))


def _ground_truth_builder(dataroot: str, location: str):
    """One builder per map file: a city's map expansion takes seconds to load and split."""
    path = Path(dataroot) / 'maps' / 'expansion' / f'{location}.json'
    stat = path.stat() if path.is_file() else None
    version = (stat.st_mtime_ns, stat.st_size) if stat else None
    return _cached_builder(dataroot, location, version)


@functools.lru_cache(maxsize=4)
def _cached_builder(dataroot: str, location: str, version: tuple | None):
    """The builder of one map file, cached by all three arguments.

    ``version`` (the file's mtime and size) is never read here: it is part of the cache key
    only, so that a map file replaced on disk is loaded afresh.
    """
    from insmapper_ros.data.ground_truth import GroundTruthBuilder

    return GroundTruthBuilder(load_nuscenes_map(dataroot, location))


def convert_scene(nusc, scene_name: str, out_bag: Path, *, sweeps: bool = False,
                  ground_truth: bool = True, strict: bool = False, overwrite: bool = False,
                  progress: Callable[[int], None] | None = None) -> SceneSummary:
    """Convert one scene of an open ``NuScenes`` into the bag directory ``out_bag``.

    Raises:
        DataError: unknown scene, missing map expansion, or (with ``strict``) a bad image.
    """
    scene = find_scene(nusc, scene_name)
    samples = list(iter_samples(nusc, scene))
    if not samples or not samples[0].images:
        raise DataError(f'scene {scene_name!r} has no samples with camera images')
    images = (iter_sweep_images(nusc, scene) if sweeps
              else [im for s in samples for im in s.images])
    rig = Rig(f'nuscenes-{scene_name}', tuple(im.camera_model for im in samples[0].images))
    gt = None
    if ground_truth:
        builder = _ground_truth_builder(str(nusc.dataroot), scene_location(nusc, scene))

        def gt(map_from_base):
            return builder.build(map_from_base, n_points=None)

    return write_scene_bag(scene_name, out_bag, rig,
                           [SceneSample(s.stamp_ns, s.map_from_base) for s in samples],
                           [_scene_image(im) for im in images], gt, strict=strict,
                           overwrite=overwrite, progress=progress)


def build_parser() -> argparse.ArgumentParser:
    """Command-line options of ``insmapper convert-nuscenes``."""
    parser = argparse.ArgumentParser(
        prog='insmapper convert-nuscenes',
        description='Convert nuScenes scenes (real or generated dataroot) to rosbag2 MCAP bags, '
                    'one bag directory per scene: camera images (JPEG bytes unchanged), '
                    'camera_info, /tf_static, /tf and ground truth from the map expansion.')
    parser.add_argument('--dataroot', required=True, type=Path, help='nuScenes dataroot')
    parser.add_argument('--version', default='v1.0-mini', help='table folder (v1.0-mini)')
    parser.add_argument('--scene', action='append', dest='scenes', metavar='NAME',
                        help='scene to convert (repeatable); default: every scene')
    parser.add_argument('--out', required=True, type=Path,
                        help='output folder; each scene becomes <out>/<scene name>/')
    parser.add_argument('--sweeps', action='store_true',
                        help='also convert the non-keyframe camera images (12 Hz)')
    add_bag_output_flags(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the converter; returns the exit status (0 ok, 1 error)."""
    args = build_parser().parse_args(argv)
    nusc, names = None, []

    def plan() -> tuple[list[str], int]:
        nonlocal nusc, names
        nusc = open_nuscenes(args.dataroot, args.version)
        names = args.scenes or [s['name'] for s in nusc.scene]
        scenes = [find_scene(nusc, name) for name in names]
        return names, sum(_image_count(nusc, s, args.sweeps) for s in scenes)

    def convert(i: int, progress: Callable[[int], None]) -> SceneSummary:
        return convert_scene(nusc, names[i], args.out / names[i], sweeps=args.sweeps,
                             ground_truth=not args.no_ground_truth, strict=args.strict,
                             overwrite=args.overwrite, progress=progress)

    return run_conversions(plan, convert, args.quiet)


def _image_count(nusc, scene: dict, sweeps: bool) -> int:
    if sweeps:
        return len(iter_sweep_images(nusc, scene))
    return sum(len(s.images) for s in iter_samples(nusc, scene))


if __name__ == '__main__':
    sys.exit(main())
