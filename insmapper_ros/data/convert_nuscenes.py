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
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from insmapper_ros.bags import BagWriter
from insmapper_ros.data.bag_layout import (
    SceneBagWriter,
    describe_counts,
    image_format,
    jpeg_problem,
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


@dataclass
class SceneSummary:
    """What one scene's conversion wrote and skipped."""

    scene: str
    bag: Path
    samples: int = 0
    images: int = 0
    skipped: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0


def _read_image(image: CameraImage) -> tuple[bytes | None, str | None]:
    """The image's bytes, or None and the reason it is unusable."""
    try:
        data = image.path.read_bytes()
    except OSError as err:
        return None, f'cannot read {image.path}: {err.strerror or err}'
    problem = jpeg_problem(data)
    if problem is not None:
        return None, f'corrupt image {image.path}: {problem}'
    return data, None


def convert_scene(nusc, scene_name: str, out_bag: Path, *, sweeps: bool = False,
                  ground_truth: bool = True, strict: bool = False, overwrite: bool = False,
                  progress: Callable[[int], None] | None = None) -> SceneSummary:
    """Convert one scene of an open ``NuScenes`` into the bag directory ``out_bag``.

    Raises:
        DataError: unknown scene, missing map expansion, or (with ``strict``) a bad image.
    """
    start = time.perf_counter()
    scene = find_scene(nusc, scene_name)
    samples = list(iter_samples(nusc, scene))
    images = (iter_sweep_images(nusc, scene) if sweeps
              else sorted((im for s in samples for im in s.images),
                          key=lambda im: (im.stamp_ns, im.camera)))
    rig = Rig(f'nuscenes-{scene_name}', tuple(im.camera_model for im in samples[0].images))
    gt_builder = None
    if ground_truth:
        from insmapper_ros.data.ground_truth import GroundTruthBuilder

        gt_builder = GroundTruthBuilder(load_nuscenes_map(nusc.dataroot,
                                                          scene_location(nusc, scene)))
    # Events in time order; at equal stamps the sample (pose, ground truth) goes first.
    events = sorted([(s.stamp_ns, 0, i) for i, s in enumerate(samples)]
                    + [(im.stamp_ns, 1, i) for i, im in enumerate(images)])
    summary = SceneSummary(scene_name, out_bag, samples=len(samples))
    with BagWriter(out_bag, overwrite=overwrite) as writer:
        layout = SceneBagWriter(writer, rig.camera_names, ground_truth=ground_truth)
        layout.static_tf(rig, events[0][0])
        for stamp_ns, kind, index in events:
            if kind == 0:
                sample = samples[index]
                layout.pose(stamp_ns, sample.map_from_base)
                if gt_builder is not None:
                    layout.ground_truth(stamp_ns, gt_builder.build(sample.map_from_base,
                                                                   n_points=None))
                continue
            image = images[index]
            data, problem = _read_image(image)
            if problem is not None:
                if strict:
                    raise DataError(f'scene {scene_name!r}: {problem}')
                summary.skipped.append(problem)
            else:
                layout.pose(stamp_ns, image.map_from_base)
                layout.camera_info(image.camera_model, stamp_ns)
                layout.image(image.camera, stamp_ns, data, image_format(data))
                summary.images += 1
            if progress is not None:
                progress(1)
        summary.counts = dict(writer.counts)
    summary.seconds = time.perf_counter() - start
    return summary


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
    parser.add_argument('--no-ground-truth', action='store_true',
                        help='do not write /ground_truth/* (no map expansion needed)')
    parser.add_argument('--strict', action='store_true',
                        help='fail on the first missing or corrupt image instead of skipping')
    parser.add_argument('--overwrite', action='store_true', help='replace existing bags')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the converter; returns the exit status (0 ok, 1 error)."""
    from tqdm import tqdm

    args = build_parser().parse_args(argv)
    try:
        nusc = open_nuscenes(args.dataroot, args.version)
        names = args.scenes or [s['name'] for s in nusc.scene]
        scenes = [find_scene(nusc, name) for name in names]
        total = sum(_image_count(nusc, s, args.sweeps) for s in scenes)
        summaries = []
        with tqdm(total=total, unit='img', disable=args.quiet, file=sys.stderr) as bar:
            for name in names:
                bar.set_description(name)
                summaries.append(convert_scene(
                    nusc, name, args.out / name, sweeps=args.sweeps,
                    ground_truth=not args.no_ground_truth, strict=args.strict,
                    overwrite=args.overwrite, progress=bar.update))
    except DataError as err:
        print(f'error: {err}', file=sys.stderr)
        return 1
    for s in summaries:
        rate = s.images / s.seconds if s.seconds > 0 else 0.0
        print(f'{s.scene}: {s.samples} samples, {s.images} images, {len(s.skipped)} skipped, '
              f'{s.seconds:.1f} s ({rate:.1f} images/s) -> {s.bag}')
        print(describe_counts(s.counts))
        for reason in s.skipped:
            print(f'  skipped: {reason}')
    return 0


def _image_count(nusc, scene: dict, sweeps: bool) -> int:
    if sweeps:
        return len(iter_sweep_images(nusc, scene))
    return sum(len(s.images) for s in iter_samples(nusc, scene))


if __name__ == '__main__':
    sys.exit(main())
