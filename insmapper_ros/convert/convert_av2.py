"""Argoverse 2 sensor log -> rosbag2 MCAP, in the layout of :mod:`bag_layout`.

Reads a log directory in AV2's real layout (:mod:`insmapper_ros.data.av2` for the map, poses,
calibration and ground height)::

    <log>/sensors/cameras/<ring_camera>/<timestamp_ns>.jpg   (7 ring cameras, 20 Hz)
    <log>/calibration/{intrinsics,egovehicle_SE3_sensor}.feather
    <log>/city_SE3_egovehicle.feather
    <log>/map/log_map_archive_*.json

Samples are taken every ``--interval`` seconds (0.5 s) at ``ring_front_center`` image times;
each sample takes, per ring camera, the image nearest in time (within ``--max-offset``, 50 ms;
a camera without one is reported and counted). ``--all-images`` writes every camera image
between the first and last sample instead. Each image's ego pose is the pose table
interpolated at its timestamp; ground truth (map JSON, :mod:`ground_truth`) at each sample
time. Camera names keep AV2's names (``ring_front_center`` ...).

``--render`` is for logs without images (as in ``../shared/data/av2/``, or a motion-forecasting
scenario folder): frames are rendered from the log's map at the sampled poses with the log's
calibration scaled by ``--scale`` (0.5), every camera at the sample time, ground height from
the log's raster.

Deviation: AV2 images have radial distortion (k1..k3); the project treats them as rectified
(camera_info carries zero distortion), as the AV2 source does.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from insmapper_ros.convert.cli import add_bag_output_flags, run_conversions
from insmapper_ros.convert.scene_bag import (
    SceneImage,
    SceneSample,
    SceneSummary,
    file_reader,
    write_scene_bag,
)
from insmapper_ros.errors import DataError
from insmapper_ros.rig import CameraModel, Rig

REFERENCE_CAMERA = 'ring_front_center'


def find_camera_images(log_dir: Path,
                       cameras: tuple[str, ...]) -> dict[str, list[tuple[int, Path]]]:
    """``sensors/cameras/<cam>/<timestamp_ns>.jpg`` per camera, sorted by stamp.

    Raises:
        DataError: when ``sensors/cameras`` or a camera folder is missing or empty.
    """
    root = log_dir / 'sensors' / 'cameras'
    if not root.is_dir():
        raise DataError(f'AV2 log {str(log_dir)!r} has no sensors/cameras/ (use --render to '
                        'render frames for a log without images)')
    out = {}
    for cam in cameras:
        files = sorted((int(p.stem), p) for p in (root / cam).glob('*.jpg') if p.stem.isdigit())
        if not files:
            raise DataError(f'AV2 log {str(log_dir)!r}: no <timestamp_ns>.jpg images in '
                            f'{str(root / cam)!r}')
        out[cam] = files
    return out


def sample_stamps(stamps: np.ndarray, interval_s: float) -> list[int]:
    """Stamps nearest to t0, t0 + interval, ... (no repeats)."""
    step = int(round(interval_s * 1e9))
    picked: list[int] = []
    for target in range(int(stamps[0]), int(stamps[-1]) + 1, step):
        j = int(np.argmin(np.abs(stamps - target)))
        if not picked or picked[-1] != int(stamps[j]):
            picked.append(int(stamps[j]))
    return picked


def _pose_at(poses, stamp_ns: int) -> np.ndarray:
    from insmapper_ros.data.nuscenes_writer import interpolate_pose

    return interpolate_pose(poses, stamp_ns)


def _image_events(log_dir: Path, rig: Rig, poses, interval_s: float, max_offset_s: float,
                  all_images: bool, max_samples: int | None,
                  missing: list[str]) -> tuple[list[SceneSample], list[SceneImage]]:
    """Samples and images of a log with real camera images."""
    files = find_camera_images(log_dir, rig.camera_names)
    ref = rig.camera_names[0] if REFERENCE_CAMERA not in files else REFERENCE_CAMERA
    first, last = poses[0].stamp_ns, poses[-1].stamp_ns
    ref_stamps = np.array([s for s, _ in files[ref] if first <= s <= last], dtype=np.int64)
    if not len(ref_stamps):
        raise DataError(f'AV2 log {str(log_dir)!r}: no {ref} image inside the pose table\'s '
                        f'time range [{first}, {last}]')
    stamps = sample_stamps(ref_stamps, interval_s)[:max_samples]
    samples = [SceneSample(t, _pose_at(poses, t)) for t in stamps]
    chosen: list[tuple[CameraModel, int, Path]] = []
    for cam in rig.cameras:
        cam_stamps = np.array([s for s, _ in files[cam.name]], dtype=np.int64)
        if all_images:
            keep = (cam_stamps >= stamps[0] - int(max_offset_s * 1e9)) & (
                cam_stamps <= stamps[-1] + int(max_offset_s * 1e9))
            chosen += [(cam, int(s), files[cam.name][i][1]) for i, s in
                       zip(np.flatnonzero(keep), cam_stamps[keep], strict=True)]
            continue
        for t in stamps:
            j = int(np.argmin(np.abs(cam_stamps - t)))
            if abs(int(cam_stamps[j]) - t) > max_offset_s * 1e9:
                missing.append(f'{cam.name}: no image within {max_offset_s} s of sample {t}')
                continue
            chosen.append((cam, int(cam_stamps[j]), files[cam.name][j][1]))
    images = [SceneImage(cam, s, _pose_at(poses, s), file_reader(p), str(p))
              for cam, s, p in chosen]
    return samples, images


def scaled_rig(rig: Rig, scale: float) -> Rig:
    """The rig with image sizes and intrinsics scaled by ``scale`` (same field of view)."""
    from insmapper_ros.data.builtin_rigs import scaled_intrinsics

    cams = []
    for c in rig.cameras:
        w, h = max(int(round(c.width * scale)), 1), max(int(round(c.height * scale)), 1)
        cams.append(CameraModel(c.name, scaled_intrinsics(c.intrinsics, w / c.width,
                                                          h / c.height),
                                w, h, c.base_from_optical))
    return Rig(rig.name, tuple(cams))


def _render_events(world, rig: Rig, max_samples: int | None, quality: int,
                   seed: int) -> tuple[list[SceneSample], list[SceneImage]]:
    """Samples at the world's poses and one rendered image per camera at each."""
    from insmapper_ros.render.renderer import Renderer
    from msg_conversions.image import encode_rgb

    renderer = Renderer(rig)
    poses = list(world.poses)[:max_samples]
    samples = [SceneSample(p.stamp_ns, p.map_from_base) for p in poses]
    images = []
    for i, pose in enumerate(poses):
        for cam in rig.cameras:
            def read(pose=pose, cam=cam, i=i) -> bytes:
                rgb = renderer.render_camera(world.vector_map, pose.map_from_base, cam.name,
                                             seed * 1_000_003 + i, world.ground_height,
                                             scene_seed=seed)
                return encode_rgb(rgb, 'jpeg', quality)
            images.append(SceneImage(cam, pose.stamp_ns, pose.map_from_base, read,
                                     f'rendered {cam.name} at {pose.stamp_ns}'))
    return samples, images


def convert_av2_log(log_dir: str | Path, out_bag: Path, *, render: bool = False,
                    interval_s: float = 0.5, max_offset_s: float = 0.05,
                    all_images: bool = False, max_samples: int | None = None,
                    scale: float = 0.5, quality: int = 90, seed: int = 0,
                    ground_truth: bool = True, strict: bool = False, overwrite: bool = False,
                    progress: Callable[[int], None] | None = None) -> SceneSummary:
    """Convert one AV2 log (see the module docstring) into the bag directory ``out_bag``.

    Raises:
        DataError: a missing folder, map, pose table, calibration or images; with ``strict``
            also a missing camera image or a corrupt one.
        CalibrationError: a ring camera absent from the calibration.
    """
    from insmapper_ros.data.av2 import load_av2_log

    folder = Path(log_dir)
    world = load_av2_log(folder, sample_interval_s=interval_s)
    missing: list[str] = []
    if render:
        rig = scaled_rig(world.rig, scale)
        samples, images = _render_events(world, rig, max_samples, quality, seed)
    else:
        for part in ('city_SE3_egovehicle.feather', 'calibration'):
            # The AV2 loader falls back to another log's calibration; real images need their own.
            if not (folder / part).exists():
                raise DataError(f'AV2 log {str(folder)!r} has no {part}')
        from insmapper_ros.data.av2 import load_av2_poses

        rig = world.rig
        poses = tuple(load_av2_poses(folder / 'city_SE3_egovehicle.feather'))
        samples, images = _image_events(folder, rig, poses, interval_s, max_offset_s,
                                        all_images, max_samples, missing)
        if missing and strict:
            raise DataError(f'AV2 log {str(folder)!r}: {missing[0]}')
    gt = None
    if ground_truth:
        from insmapper_ros.data.ground_truth import GroundTruthBuilder

        builder = GroundTruthBuilder(world.vector_map)

        def gt(map_from_base):
            return builder.build(map_from_base, n_points=None)

    summary = write_scene_bag(folder.name, out_bag, rig, samples, images, gt, strict=strict,
                              overwrite=overwrite, progress=progress)
    summary.skipped[:0] = missing
    return summary


def build_parser() -> argparse.ArgumentParser:
    """Command-line options of ``insmapper convert-av2``."""
    parser = argparse.ArgumentParser(
        prog='insmapper convert-av2',
        description='Convert Argoverse 2 sensor logs to rosbag2 MCAP bags (one per log): the '
                    '7 ring cameras (JPEG bytes unchanged), camera_info, /tf_static, /tf and '
                    'ground truth from the log map. --render renders frames for logs that '
                    'have no images.')
    parser.add_argument('logs', nargs='+', type=Path, help='AV2 log folder(s)')
    parser.add_argument('--out', required=True, type=Path,
                        help='output folder; each log becomes <out>/<log id>/')
    parser.add_argument('--bag-name', default=None,
                        help='with a single log: write <out>/<bag name>/ instead')
    parser.add_argument('--render', action='store_true',
                        help='render camera frames from the map (for logs without images)')
    parser.add_argument('--interval', type=float, default=0.5, help='sample spacing, s (0.5)')
    parser.add_argument('--max-offset', type=float, default=0.05,
                        help='largest camera-to-sample time offset, s (0.05)')
    parser.add_argument('--all-images', action='store_true',
                        help='write every camera image, not only one per camera per sample')
    parser.add_argument('--max-samples', type=int, default=None, help='stop after N samples')
    parser.add_argument('--scale', type=float, default=0.5,
                        help='--render: image scale of the log calibration (0.5)')
    parser.add_argument('--quality', type=int, default=90, help='--render: JPEG quality')
    parser.add_argument('--seed', type=int, default=0, help='--render: render seed')
    add_bag_output_flags(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the converter; returns the exit status (0 ok, 1 error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.bag_name is not None and len(args.logs) != 1:
        parser.error('--bag-name needs exactly one log')

    def convert(i: int, progress: Callable[[int], None]) -> SceneSummary:
        log = args.logs[i]
        return convert_av2_log(
            log, args.out / (args.bag_name or log.name), render=args.render,
            interval_s=args.interval, max_offset_s=args.max_offset, all_images=args.all_images,
            max_samples=args.max_samples, scale=args.scale, quality=args.quality,
            seed=args.seed, ground_truth=not args.no_ground_truth, strict=args.strict,
            overwrite=args.overwrite, progress=progress)

    return run_conversions(lambda: ([log.name for log in args.logs], None), convert,
                           args.quiet)


if __name__ == '__main__':
    sys.exit(main())
