"""Camera sets of bags decoded once, resized and cached (docs/spec/data.md section 5).

A :class:`FrameCache` reads each bag's synchronised camera sets (:func:`insmapper_ros.bags.
read_frames`), its rig (camera_info + ``/tf_static``) and ground truth, decodes every JPEG
**once**, resizes it to the model input exactly as :func:`~insmapper_ros.model.preprocess.
preprocess_frame` would (scale ``min(H / h, W / w)``, bilinear) and keeps the uint8 result with
the correspondingly scaled intrinsics; for ``input.resize = fixed_scale`` (MapTR's presets, which
normalise before resizing) it keeps the decoded images at their own size. With
``reduced_decode`` (what ``insmapper eval`` uses, the node's default ``input.reduced_decode``) a
JPEG is decoded as the node's frame assembler decodes it, at 1/2, 1/4 or 1/8 where that still
covers twice the input of a letterbox model, with its intrinsics divided by the factor
(:func:`insmapper_ros.online.frame.reduced_decode_size`); the default (the training dataset's)
decodes at full size. With ``cache_dir`` the decoded frames also go to disk, one folder per bag
keyed by the bag's path, size and modification time, the input size (0 x 0 for raw images),
the reduced decoding's bound (when on) and :data:`CACHE_VERSION`; images are memory-mapped ``.npy``
files, so a second run (and every epoch) decodes nothing and the OS page cache holds the
pixels.

It is what evaluation needs (:func:`insmapper_ros.evaluation.predict.predict_dataset`); the
training dataset (:class:`insmapper_ros.training.dataset.BagDataset`) adds augmentation and
targets on top of it.

Frames without ground truth (camera sweeps) are skipped. Camera order is the rig order of
:func:`insmapper_ros.bags.read_rig` (:func:`insmapper_ros.rig.default_camera_order`).

Shape letters: F frames, N cameras, h/w resized image.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from insmapper_ros.errors import DataError
from insmapper_ros.map_element import MapElement
from insmapper_ros.model.config import InputConfig, ModelConfig
from insmapper_ros.model.preprocess import resize_scale
from insmapper_ros.online.frame import reduced_decode_size
from insmapper_ros.rig import CameraModel
from msg_conversions.image import decoded_size_mismatch, image_msg_reduction, reduced_intrinsics

if TYPE_CHECKING:  # read lazily, as _decode does
    from insmapper_ros.bags.frames import BagFrame

CACHE_VERSION = 1


@dataclass(frozen=True)
class Frame:
    """One cached frame.

    Attributes:
        bag: the bag it came from.
        stamp_ns: sample time (the ground truth's stamp).
        images: N (h_i, w_i, 3) uint8 RGB, resized to fit the model input (raw for fixed_scale).
        intrinsics: (N, 3, 3) float64 intrinsics of those resized images.
        base_from_optical: (N, 4, 4) float64 ``base_link <- optical``.
        ground_truth: GT elements in ``base_link`` metres.
    """

    bag: str
    stamp_ns: int
    images: tuple[np.ndarray, ...]
    intrinsics: np.ndarray
    base_from_optical: np.ndarray
    ground_truth: tuple[MapElement, ...]


@dataclass
class _BagFrames:
    """The cached frames of one bag (arrays may be memory-mapped)."""

    bag: str
    stamps_ns: np.ndarray  # (F,) int64
    images: list[np.ndarray]  # N arrays (F, h_i, w_i, 3) uint8
    intrinsics: np.ndarray  # (N, 3, 3)
    base_from_optical: np.ndarray  # (N, 4, 4)
    ground_truth: list[tuple[MapElement, ...]]  # F entries


def resize_to_input(image: np.ndarray, intrinsics: np.ndarray,
                    height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Resize one image as ``preprocess_frame`` does; returns it and its scaled intrinsics."""
    h, w = image.shape[:2]
    scale = resize_scale(h, w, InputConfig(height=height, width=width))
    new_w = min(width, max(1, round(w * scale)))
    new_h = min(height, max(1, round(h * scale)))
    resized = image if (new_w, new_h) == (w, h) else cv2.resize(
        image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    k = np.asarray(intrinsics, dtype=np.float64).copy()
    k[0] *= new_w / w
    k[1] *= new_h / h
    return np.ascontiguousarray(resized), k


def _keeps_raw(config: ModelConfig) -> bool:
    """MapTR's fixed-scale preprocessing normalises the raw image, then resizes: keep it raw."""
    return config.input.resize == 'fixed_scale'


def _cache_key(bag: Path, height: int, width: int,
               decode_min_size: tuple[int, int] | None) -> str:
    files = sorted(p for p in bag.rglob('*') if p.is_file()) if bag.is_dir() else [bag]
    stat = [(p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in files]
    # Reduced decoding adds its bound, so the keys of full decoding stay those of before it.
    fields = [CACHE_VERSION, str(bag.resolve()), stat, height, width]
    text = json.dumps(fields if decode_min_size is None
                      else [*fields, 'reduced_decode', list(decode_min_size)])
    return f'{bag.name}-{hashlib.sha1(text.encode()).hexdigest()[:16]}'


def _pack_gt(ground_truth: list[tuple[MapElement, ...]]) -> dict[str, np.ndarray]:
    frame, cat, closed, length, points = [], [], [], [], []
    for f, elements in enumerate(ground_truth):
        for e in elements:
            frame.append(f)
            cat.append(int(e.category))
            closed.append(bool(e.closed))
            length.append(len(e.points_m))
            points.append(np.asarray(e.points_m, dtype=np.float64))
    return {'gt_frame': np.asarray(frame, dtype=np.int64),
            'gt_category': np.asarray(cat, dtype=np.int64),
            'gt_closed': np.asarray(closed, dtype=bool),
            'gt_length': np.asarray(length, dtype=np.int64),
            'gt_points': (np.concatenate(points) if points else np.zeros((0, 2)))}


def _unpack_gt(meta: dict[str, np.ndarray], num_frames: int) -> list[tuple[MapElement, ...]]:
    out: list[list[MapElement]] = [[] for _ in range(num_frames)]
    ends = np.cumsum(meta['gt_length'])
    starts = ends - meta['gt_length']
    for f, c, closed, s, e in zip(meta['gt_frame'], meta['gt_category'], meta['gt_closed'],
                                  starts, ends, strict=True):
        out[int(f)].append(MapElement(category=int(c), points_m=meta['gt_points'][s:e].copy(),
                                      score=1.0, closed=bool(closed)))
    return [tuple(x) for x in out]


class FrameCache:
    """Frames of one or more bags for a model input size, decoded once.

    Args:
        bags: bag directories.
        config: the model config (input size, camera count, BEV range).
        cache_dir: optional folder for the on-disk cache (created if missing).
        progress: called with 1 after each decoded frame (e.g. a tqdm bar's ``update``).
        reduced_decode: decode JPEGs as the node does by default (module docstring); False
            decodes at full size (training).

    Raises:
        DataError: a bag that cannot be read, has no frames with ground truth, or whose rig
            does not have the model's camera count.
    """

    def __init__(self, bags: Sequence[str | Path], config: ModelConfig,
                 cache_dir: str | Path | None = None,
                 progress: Callable[[int], None] | None = None,
                 reduced_decode: bool = False) -> None:
        if not bags:
            raise DataError('no bags given')
        self.config = config
        self.decode_min_size = reduced_decode_size(config.input) if reduced_decode else None
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.decoded_images = 0
        self._progress = progress
        self._bags = [self._load(Path(b)) for b in bags]
        self._index = [(b, f) for b, bag in enumerate(self._bags)
                       for f in range(len(bag.stamps_ns))]

    def __len__(self) -> int:
        """Number of frames."""
        return len(self._index)

    @property
    def bags(self) -> list[str]:
        """The bag paths, in order."""
        return [b.bag for b in self._bags]

    def frame(self, index: int) -> Frame:
        """The cached frame ``index`` (no decoding)."""
        b, f = self._index[index]
        bag = self._bags[b]
        return Frame(bag=bag.bag, stamp_ns=int(bag.stamps_ns[f]),
                     images=tuple(cam[f] for cam in bag.images), intrinsics=bag.intrinsics,
                     base_from_optical=bag.base_from_optical, ground_truth=bag.ground_truth[f])

    # -- loading -----------------------------------------------------------------------------

    def _load(self, bag: Path) -> _BagFrames:
        if not bag.exists():
            raise DataError(f'bag {str(bag)!r} does not exist')
        inp = self.config.input
        if self.cache_dir is not None:
            # size 0 x 0: raw images (fixed_scale), never confused with a letterboxed cache
            size = (0, 0) if _keeps_raw(self.config) else (inp.height, inp.width)
            folder = self.cache_dir / _cache_key(bag, *size, self.decode_min_size)
            if (folder / 'meta.npz').is_file():
                return self._read_cache(bag, folder)
        frames = self._decode(bag)
        if self.cache_dir is not None:
            self._write_cache(frames, folder)
        return frames

    def _decode(self, bag: Path) -> _BagFrames:
        from insmapper_ros.bags.frames import read_frames, read_rig

        inp = self.config.input
        rig = read_rig(bag)
        if len(rig.cameras) != inp.num_cameras:
            raise DataError(f'bag {str(bag)!r} has {len(rig.cameras)} cameras '
                            f'{list(rig.camera_names)}, the model expects {inp.num_cameras}')
        stamps, gts = [], []
        images: list[list[np.ndarray]] = [[] for _ in rig.cameras]
        intrinsics = None
        for frame in read_frames(bag, cameras=rig.camera_names):
            if frame.ground_truth is None:
                continue
            ks = []
            for i, cam in enumerate(rig.cameras):
                rgb, decoded_k = self._decoded(bag, frame, cam)
                if _keeps_raw(self.config):
                    resized, k = rgb, decoded_k
                else:
                    resized, k = resize_to_input(rgb, decoded_k, inp.height, inp.width)
                images[i].append(resized)
                ks.append(k)
            intrinsics = np.stack(ks)
            stamps.append(frame.stamp_ns)
            gts.append(tuple(frame.ground_truth))
            if self._progress is not None:
                self._progress(1)
        if not stamps:
            raise DataError(f'bag {str(bag)!r} has no camera sets with ground truth '
                            '(/ground_truth/map_elements)')
        return _BagFrames(str(bag), np.asarray(stamps, dtype=np.int64),
                          [np.stack(cam) for cam in images], intrinsics,
                          np.stack([c.base_from_optical for c in rig.cameras]), gts)

    def _decoded(self, bag: Path, frame: BagFrame, cam: CameraModel
                 ) -> tuple[np.ndarray, np.ndarray]:
        """One camera's image, decoded as the node's frame assembler does, and its K.

        Raises:
            DataError: when the decoded size is not the camera_info size (reduced by the
                decode factor).
        """
        factor = image_msg_reduction(frame.images[cam.name], self.decode_min_size)
        rgb = frame.rgb(cam.name, self.decode_min_size)
        self.decoded_images += 1
        mismatch = decoded_size_mismatch(rgb, cam.width, cam.height, factor)
        if mismatch is not None:
            raise DataError(f'bag {str(bag)!r}: {cam.name}: {mismatch}')
        return rgb, reduced_intrinsics(cam.intrinsics, factor)

    def _write_cache(self, frames: _BagFrames, folder: Path) -> None:
        tmp = folder.with_name(f'{folder.name}.tmp{os.getpid()}')
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        for i, cam in enumerate(frames.images):
            np.save(tmp / f'images_{i}.npy', cam)
        np.savez(tmp / 'meta.npz', stamps_ns=frames.stamps_ns, intrinsics=frames.intrinsics,
                 base_from_optical=frames.base_from_optical,
                 num_cameras=np.asarray(len(frames.images)), **_pack_gt(frames.ground_truth))
        try:
            tmp.rename(folder)
        except OSError:
            # Another process (a DDP rank) wrote the same cache first; theirs is identical.
            shutil.rmtree(tmp, ignore_errors=True)

    def _read_cache(self, bag: Path, folder: Path) -> _BagFrames:
        with np.load(folder / 'meta.npz', allow_pickle=False) as data:
            meta = {k: data[k] for k in data.files}
        num = len(meta['stamps_ns'])
        images = [np.load(folder / f'images_{i}.npy', mmap_mode='r')
                  for i in range(int(meta['num_cameras']))]
        if len(images) != self.config.input.num_cameras:
            raise DataError(f'cache {str(folder)!r} has {len(images)} cameras, the model '
                            f'expects {self.config.input.num_cameras}')
        return _BagFrames(str(bag), meta['stamps_ns'], images, meta['intrinsics'],
                          meta['base_from_optical'], _unpack_gt(meta, num))
