"""JPEG decode time at full size and reduced (``cv2.IMREAD_REDUCED_COLOR_2`` / ``_4``), one thread.

For the six camera images of the first frame of ``bags/sample_nuscenes`` (800x450, quality 85)
and the same images upscaled to nuScenes' 1600x900 and re-encoded at quality 85, times
:func:`msg_conversions.image.compressed_to_rgb` at full size (``min_size`` None) and with the
``min_size`` that allows each reduction, and prints the median milliseconds per image, the
ratio to the full decode, and how far the network input made from the reduced decode
(bilinear resize to the letterboxed size, as ``preprocess_frame`` does) is from full decode +
INTER_AREA and from full decode + INTER_LINEAR (the path without reduction): mean absolute
difference in grey levels (0-255), averaged over the six cameras.

Then the node's share, for the six 1600x900 JPEGs as one camera set: the median time of
:meth:`insmapper_ros.online.frame.FrameAssembler.assemble` (checks + decoding, on the node's
decode threads, ``min(6, CPU count)``, and on one thread) and of
:func:`~insmapper_ros.model.preprocess.preprocess_frame` (letterbox resize + normalisation, the
part of the model time the decoded size changes), with ``decode_min_size`` None (full decode,
``input.reduced_decode: false``) and the network input (the node's default), interleaved pass
by pass so both see the same load; and the ratio reduced / full.

Usage::

    python benchmarks/image_decode.py [--repeats 20] [--input 320x176]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault('OMP_NUM_THREADS', '1')

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from insmapper_ros.bags.reader import iter_messages  # noqa: E402
from insmapper_ros.online.frame import FrameAssembler  # noqa: E402
from insmapper_ros.online.sync import SyncedSet  # noqa: E402
from msg_conversions.camera_info import intrinsics_to_camera_info_msg  # noqa: E402
from msg_conversions.image import (  # noqa: E402
    JPEG_REDUCTIONS,
    compressed_to_rgb,
    encode_rgb,
    encoded_to_compressed_msg,
    reduced_size,
)
from msg_conversions.types import rosbags_types  # noqa: E402

BAG = Path(__file__).resolve().parents[1] / 'bags' / 'sample_nuscenes'
CAMERAS = ('cam_front', 'cam_front_right', 'cam_front_left', 'cam_back', 'cam_back_left',
           'cam_back_right')


class _Jpeg:
    """The two fields ``compressed_to_rgb`` reads."""

    def __init__(self, data: bytes) -> None:
        self.format = 'jpeg'
        self.data = data


def sample_jpegs() -> list[bytes]:
    """The first JPEG of each camera topic of the sample bag, in :data:`CAMERAS` order."""
    topics = {f'/cameras/{c}/image_rect/compressed': c for c in CAMERAS}
    first: dict[str, bytes] = {}
    for message in iter_messages(BAG, list(topics)):
        first.setdefault(topics[message.topic], bytes(message.msg.data))
        if len(first) == len(CAMERAS):
            break
    return [first[c] for c in CAMERAS]


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return float(np.median(times))


def _mad(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.int16) - b.astype(np.int16)).mean())


def report(label: str, jpegs: list[bytes], network: tuple[int, int], repeats: int) -> None:
    """Print one line per decode reduction that still covers ``network`` (width, height)."""
    messages = [_Jpeg(data) for data in jpegs]
    full = [compressed_to_rgb(m) for m in messages]
    height, width = full[0].shape[:2]
    scale = min(network[1] / height, network[0] / width)
    letterboxed = (round(width * scale), round(height * scale))
    area = [cv2.resize(f, letterboxed, interpolation=cv2.INTER_AREA) for f in full]
    linear = [cv2.resize(f, letterboxed, interpolation=cv2.INTER_LINEAR) for f in full]
    base_ms = None
    for factor in JPEG_REDUCTIONS:
        size = reduced_size(width, height, factor)
        if size[0] < network[0] or size[1] < network[1]:
            continue
        min_size = None if factor == 1 else size
        ms = _median_ms(lambda size=min_size: [compressed_to_rgb(m, min_size=size)
                                               for m in messages], repeats) / len(messages)
        base_ms = base_ms or ms
        ours = [cv2.resize(compressed_to_rgb(m, min_size=min_size), letterboxed,
                           interpolation=cv2.INTER_LINEAR) for m in messages]
        print(f'{label:9s} 1/{factor}  {size[0]:4d}x{size[1]:<4d} {ms:8.2f} ms  '
              f'{ms / base_ms:5.2f}  '
              f'{np.mean([_mad(o, a) for o, a in zip(ours, area, strict=True)]):11.2f}  '
              f'{np.mean([_mad(o, li) for o, li in zip(ours, linear, strict=True)]):13.2f}',
              flush=True)


def assembler_report(jpegs: list[bytes], network: tuple[int, int], repeats: int) -> None:
    """Print the frame assembler's and preprocessing's median ms per set, full vs reduced."""
    import torch

    from insmapper_ros.model.config import InputConfig
    from insmapper_ros.model.preprocess import preprocess_frame

    torch.set_num_threads(1)
    types = rosbags_types()
    width, height = 1600, 900
    k = np.array([[1266.0, 0.0, 816.3], [0.0, 1266.0, 491.5], [0.0, 0.0, 1.0]])  # nuScenes-like
    info = intrinsics_to_camera_info_msg(k, width, height, types, 0, 'x')
    synced = SyncedSet(0, CAMERAS, (0,) * len(CAMERAS),
                       tuple(encoded_to_compressed_msg(j, types, 0, 'x') for j in jpegs),
                       (0,) * len(CAMERAS))
    config = InputConfig(num_cameras=len(CAMERAS), width=network[0], height=network[1])
    node_threads = min(len(CAMERAS), os.cpu_count() or 1)
    print(f'# the node per 6-camera 1600x900 set: FrameAssembler.assemble and preprocess_frame '
          f'(input {network[0]}x{network[1]}), median of {repeats} interleaved passes, ms')
    print('decode_threads  decode    assemble  preprocess  sum     ratio')
    for threads in sorted({node_threads, 1}, reverse=True):
        assemblers = {}
        for name, min_size in (('full', None), ('reduced', network)):
            assemblers[name] = FrameAssembler(CAMERAS, lambda camera: np.eye(4), threads,
                                              decode_min_size=min_size)
            for camera in CAMERAS:
                assemblers[name].set_camera_info(camera, info)
        times: dict[str, list[tuple[float, float]]] = {name: [] for name in assemblers}
        try:
            for _ in range(repeats + 1):  # the first pass warms up
                for name, assembler in assemblers.items():
                    start = time.perf_counter()
                    frame = assembler.assemble(synced)
                    middle = time.perf_counter()
                    preprocess_frame(frame.images, frame.intrinsics, frame.base_from_optical,
                                     config, channels_last=True)
                    end = time.perf_counter()
                    times[name].append(((middle - start) * 1e3, (end - middle) * 1e3))
        finally:
            for assembler in assemblers.values():
                assembler.close()
        medians = {name: (float(np.median([t[0] for t in values[1:]])),
                          float(np.median([t[1] for t in values[1:]])))
                   for name, values in times.items()}
        full_sum = sum(medians['full'])
        for name, (assemble_ms, preprocess_ms) in medians.items():
            total = assemble_ms + preprocess_ms
            print(f'{threads:14d}  {name:8s} {assemble_ms:8.2f}  {preprocess_ms:10.2f}  '
                  f'{total:6.2f}  {total / full_sum:5.2f}', flush=True)
        saved = full_sum - sum(medians['reduced'])
        print(f'{threads:14d}  saved    {saved:.1f} ms per set '
              f'(assemble {medians["full"][0] / medians["reduced"][0]:.2f}x faster)', flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--repeats', type=int, default=20, help='timed passes (default 20)')
    parser.add_argument('--input', default='320x176',
                        help='network input WxH the decode must cover (default 320x176)')
    args = parser.parse_args()
    network = tuple(int(v) for v in args.input.split('x'))
    cv2.setNumThreads(1)
    jpegs = sample_jpegs()
    upscaled = [encode_rgb(cv2.resize(compressed_to_rgb(_Jpeg(j)), (1600, 900),
                                      interpolation=cv2.INTER_CUBIC), 'jpeg', 85)
                for j in jpegs]
    print(f'# OpenCV {cv2.__version__}, 1 thread, network input {network[0]}x{network[1]}, '
          f'median of {args.repeats}, per image; MAD = mean |difference| in grey levels of the '
          'bilinear-resized network input')
    print('source    decode  size      time          ratio  MAD_vs_area  MAD_vs_linear')
    report('bag', jpegs, network, args.repeats)
    report('1600x900', upscaled, network, args.repeats)
    assembler_report(upscaled, network, args.repeats)


if __name__ == '__main__':
    main()
