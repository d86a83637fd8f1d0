"""JPEG decode time at full size and reduced (``cv2.IMREAD_REDUCED_COLOR_2`` / ``_4``), one thread.

For the six camera images of the first frame of ``bags/sample_nuscenes`` (800x450, quality 85)
and the same images upscaled to nuScenes' 1600x900 and re-encoded at quality 85, times
:func:`msg_conversions.image.compressed_to_rgb` at full size (``min_size`` None) and with the
``min_size`` that allows each reduction, and prints the median milliseconds per image, the
ratio to the full decode, and how far the network input made from the reduced decode
(bilinear resize to the letterboxed size, as ``preprocess_frame`` does) is from full decode +
INTER_AREA and from full decode + INTER_LINEAR (the path without reduction): mean absolute
difference in grey levels (0-255), averaged over the six cameras.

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
from msg_conversions.image import (  # noqa: E402
    JPEG_REDUCTIONS,
    compressed_to_rgb,
    encode_rgb,
    reduced_size,
)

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


if __name__ == '__main__':
    main()
