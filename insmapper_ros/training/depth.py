"""Depth supervision from the renderer's depth: targets and loss of a MapTRv2 aid (off by default).

MapTRv2 (``LSSTransform.get_depth_loss``, from BEVDepth) projects the LiDAR points into every
camera, keeps the nearest depth of each feature cell (``get_downsampled_gt_depth``: the minimum
over the cell's pixels with a point), puts it in one of the ``dbound`` = [1, 35) m bins of 0.5 m
(68 bins) and trains the softmax of its depth net with binary cross-entropy against the one-hot
bin on the cells with a point, weight 3.0 (``loss_depth_weight``). It selects only the one-hot
entries (``fg_mask = depth_labels > 0``), so that BCE is ``-log p(true bin)`` per cell: the
cross-entropy of the softmax, summed over the cells with depth and divided by their count, which
is what :func:`depth_loss` computes. Enabled by ``aux.depth_weight`` > 0 in the model config;
the head (:class:`~insmapper_ros.model.heads.DepthHead`) runs on the neck output in training mode
only, so inference never pays for it. Not part of the InsMapper paper setting.

The depth comes from the bags of ``insmapper make-worlds --depth``: every camera's exact
rendered depth (metres along the optical axis; :mod:`insmapper_ros.render.renderer`), min-pooled
over blocks of pixels in the bag (:mod:`insmapper_ros.bags.layout`). Target of camera n (at
:func:`depth_targets`): feature cell (r, c), which covers input pixels ``[r * s, (r + 1) * s) x
[c * s, (c + 1) * s)`` (s the backbone's output stride, as in
:mod:`insmapper_ros.training.pv_seg`), takes the nearest depth of the blocks whose centre lands
in it under the sample's own image -> input mapping (``K_in K^-1``, read from the sample's
``projections``: the letterbox resize for ``small_lite``, or a fixed scale). A block is taken
whole, never interpolated across an edge; cells no block lands in (the padding) or with no
depth stay invalid (0), and so are depths outside the bins (:func:`depth_labels`).

Deviations from MapTRv2:

- Dense rendered depth instead of sparse LiDAR: every pixel that shows the ground or an
  obstacle nearer than the renderer's haze has a depth; the sky has none.
- A cell's extent is that of its blocks: the block centres decide, so it is off by up to half a
  block (4 image pixels with the default 8-pixel blocks, 1.8 input pixels at ``small_lite``'s
  scale of 0.44, against 16-pixel cells).
- The head is a small convolution (:class:`~insmapper_ros.model.heads.DepthHead`) instead of
  MapTRv2's camera-aware ``DepthNet``, and its depth feeds nothing: MapTRv2's LSS encoder lifts
  the features with it, the GKT view transform here samples the features at pillar projections.

Shape letters: B batch, N cameras, D depth bins, F frames, h/w feature grid, H/W image.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (the usual alias)

from insmapper_ros import topics as names
from insmapper_ros.errors import DataError, InputError
from insmapper_ros.model.heads import DEPTH_BINS_M, num_depth_bins

DEPTH_LOSS_WEIGHT = 3.0  # MapTRv2 LSSTransform loss_depth_weight, the value to switch on with
STAMP_TOLERANCE_NS = 50_000_000  # a depth image belongs to the frame within 50 ms of its stamp
_CACHE_VERSION = 1


def depth_labels(depth_m: torch.Tensor) -> torch.Tensor:
    """Depth (metres, 0 = none) -> bin index in [0, D) of :data:`DEPTH_BINS_M`, -1 = invalid.

    Bin k holds ``[first + k * width, first + (k + 1) * width)``, MapTRv2's binning; depths
    below the first bin or at / beyond the end are invalid, as MapTRv2 drops them.
    """
    first, _, width = DEPTH_BINS_M
    bins = torch.floor((depth_m.float() - first) / width).long()
    valid = (depth_m >= first) & (bins < num_depth_bins())
    return torch.where(valid, bins, torch.full_like(bins, -1))


def depth_loss(logits: torch.Tensor, depth_m: torch.Tensor, weight: float) -> torch.Tensor:
    """``weight`` x cross-entropy of (B, N, D, h, w) logits against the depth bins, cell mean.

    Cells without a valid depth (:func:`depth_labels`) contribute nothing, not even gradient;
    the sum over the valid cells is divided by their count (at least 1, MapTRv2).

    Args:
        logits: (B, N, D, h, w) depth-bin logits (any float dtype; the loss runs in float32).
        depth_m: (B, N, h, w) target depth per cell, metres, 0 = none.
        weight: the loss weight (``aux.depth_weight``).

    Raises:
        InputError: when the depth is not the logits' grid or the logits have another bin count.
    """
    if (logits.dim() != 5 or depth_m.shape != logits.shape[:2] + logits.shape[3:]
            or logits.shape[2] != num_depth_bins()):
        raise InputError(f'depth targets {tuple(depth_m.shape)} do not match the logits '
                         f'{tuple(logits.shape)} (expected (B, N, {num_depth_bins()}, h, w) '
                         'logits and (B, N, h, w) depths)')
    labels = depth_labels(depth_m.to(logits.device)).flatten()  # (B*N*h*w,)
    # (B, N, D, h, w) -> (B*N*h*w, D)
    flat = logits.float().movedim(2, -1).reshape(-1, logits.shape[2])
    valid = labels >= 0
    log_p = F.log_softmax(flat[valid], dim=-1)
    picked = log_p.gather(1, labels[valid, None])
    return -weight * picked.sum() / max(1, int(valid.sum()))


def input_from_image(projections: np.ndarray, base_from_optical: np.ndarray,
                     intrinsics: np.ndarray) -> np.ndarray:
    """(N, 3, 3) image pixels -> input pixels of a sample: ``K_in K^-1`` per camera.

    Args:
        projections: (N, 4, 4) base_link -> input pixels, the sample's.
        base_from_optical: (N, 4, 4) ``base_link <- optical``.
        intrinsics: (N, 3, 3) K of the full images (their camera_info).
    """
    # projection @ base_from_optical maps optical points to (u*z, v*z, z, 1): K_in in [:3, :3]
    k_in = (np.asarray(projections, np.float64) @ np.asarray(base_from_optical, np.float64))
    return k_in[:, :3, :3] @ np.linalg.inv(np.asarray(intrinsics, np.float64))


def depth_targets(depths_m: Sequence[np.ndarray], images_hw: Sequence[tuple[int, int]],
                  mapping: np.ndarray, input_hw: tuple[int, int], stride: int) -> np.ndarray:
    """(N, h, w) float32 target depth per feature cell (module docstring), 0 = none.

    Args:
        depths_m: N (H_d, W_d) block-pooled depths, metres, 0 = none (a bag's depth images).
        images_hw: N (H, W) full image sizes the depths were pooled from.
        mapping: (N, 3, 3) image pixels -> input pixels (:func:`input_from_image`).
        input_hw: (H, W) of the padded network input.
        stride: the backbone's output stride.

    Raises:
        DataError: when a depth image is no block pooling of its image
            (:func:`~insmapper_ros.bags.layout.depth_block`).
    """
    from insmapper_ros.bags.layout import depth_block
    from insmapper_ros.training.pv_seg import feature_size

    height, width = feature_size(*input_hw, stride)
    out = np.full((len(depths_m), height * width), np.inf, dtype=np.float32)
    for cam, (depth, (img_h, img_w)) in enumerate(zip(depths_m, images_hw, strict=True)):
        block = depth_block((img_h, img_w), depth.shape)
        # Block centres in image pixel coordinates (the last block may be cut by the edge).
        rows = (np.arange(depth.shape[0]) * block
                + np.minimum(np.arange(1, depth.shape[0] + 1) * block, img_h) - 1) / 2.0
        cols = (np.arange(depth.shape[1]) * block
                + np.minimum(np.arange(1, depth.shape[1] + 1) * block, img_w) - 1) / 2.0
        vv, uu = np.meshgrid(rows, cols, indexing='ij')
        keep = depth > 0
        pixels = np.stack([uu[keep], vv[keep], np.ones(int(keep.sum()))])  # (3, M)
        mapped = mapping[cam] @ pixels
        r = np.floor(mapped[1] / mapped[2] / stride).astype(np.int64)
        c = np.floor(mapped[0] / mapped[2] / stride).astype(np.int64)
        inside = (r >= 0) & (r < height) & (c >= 0) & (c < width)
        np.minimum.at(out[cam], r[inside] * width + c[inside], depth[keep][inside])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(len(depths_m), height, width)


def _cache_file(cache_dir: Path, bag: Path, cameras: Sequence[str],
                stamps_ns: Sequence[int]) -> Path:
    files = sorted(p for p in bag.rglob('*') if p.is_file())
    stat = [(p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in files]
    text = json.dumps([_CACHE_VERSION, str(bag.resolve()), stat, list(cameras),
                       [int(s) for s in stamps_ns]])
    return cache_dir / 'depth' / f'{bag.name}-{hashlib.sha1(text.encode()).hexdigest()[:16]}.npz'


class BagDepth:
    """The depth images of one bag's frames, per camera (memory: uint16 millimetres).

    Args:
        bag: the bag directory.
        stamps_ns: the sample stamps of the frames (the frame cache's), in order.
        cache_dir: optional folder: the depths are read from / written to
            ``<cache_dir>/depth/<bag>-<key>.npz`` (key: the bag's files, cameras and stamps).

    Attributes:
        cameras: the rig's camera names (model order).
        images_hw: (N, 2) full image sizes (camera_info).
        intrinsics: (N, 3, 3) K of the full images.
        millimetres: N (F, H_d, W_d) uint16 arrays, 0 = none.
        decoded: depth images decoded by this instance (0 when read from the cache).

    Raises:
        DataError: when the bag lacks the depth topic of a camera (not made with
            ``make-worlds --depth``) or a frame's depth image (none within
            :data:`STAMP_TOLERANCE_NS` of its stamp), or a depth image is unreadable.
    """

    def __init__(self, bag: str | Path, stamps_ns: Sequence[int],
                 cache_dir: str | Path | None = None) -> None:
        from insmapper_ros.bags.frames import read_rig

        bag = Path(bag)
        rig = read_rig(bag)
        self.cameras = rig.camera_names
        self.images_hw = np.array([(c.height, c.width) for c in rig.cameras], dtype=np.int64)
        self.intrinsics = np.stack([c.intrinsics for c in rig.cameras])
        self.decoded = 0
        cache = (None if cache_dir is None
                 else _cache_file(Path(cache_dir), bag, self.cameras, stamps_ns))
        if cache is not None and cache.is_file():
            with np.load(cache, allow_pickle=False) as data:
                self.millimetres = [data[f'depth_{i}'] for i in range(len(self.cameras))]
            return
        self.millimetres = self._read(bag, stamps_ns)
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            partial = cache.with_name(f'{cache.stem}.{os.getpid()}.partial.npz')
            np.savez(partial, **{f'depth_{i}': d for i, d in enumerate(self.millimetres)})
            partial.replace(cache)  # never a torn file; a DDP rank's identical copy may win

    def depths_m(self, frame: int) -> list[np.ndarray]:
        """N (H_d, W_d) float32 depths of one frame (its index in the bag), metres."""
        return [d[frame].astype(np.float32) / 1000.0 for d in self.millimetres]

    def _read(self, bag: Path, stamps_ns: Sequence[int]) -> list[np.ndarray]:
        from insmapper_ros.bags import bag_topics
        from insmapper_ros.bags.layout import decode_depth_mm
        from insmapper_ros.bags.reader import iter_messages
        from msg_conversions.time import stamp_to_ns

        topics = {names.depth_topic(c): i for i, c in enumerate(self.cameras)}
        missing = sorted(set(topics) - set(bag_topics(bag)))
        if missing:
            raise DataError(f'bag {str(bag)!r} has no depth topics {missing} (aux.depth_weight '
                            'needs bags made with insmapper make-worlds --depth)')
        found: list[dict[int, bytes]] = [{} for _ in self.cameras]
        for m in iter_messages(bag, list(topics)):
            found[topics[m.topic]][stamp_to_ns(m.msg.header.stamp)] = bytes(m.msg.data)
        out = []
        for cam, images in zip(self.cameras, found, strict=True):
            have = np.array(sorted(images), dtype=np.int64)
            frames = []
            for stamp in stamps_ns:
                nearest = int(have[np.argmin(np.abs(have - stamp))]) if len(have) else None
                if nearest is None or abs(nearest - stamp) > STAMP_TOLERANCE_NS:
                    raise DataError(f'bag {str(bag)!r}: no {names.depth_topic(cam)} image '
                                    f'within {STAMP_TOLERANCE_NS / 1e6:.0f} ms of frame {stamp}')
                try:
                    frames.append(decode_depth_mm(images[nearest]))
                except DataError as err:
                    raise DataError(f'bag {str(bag)!r}: {names.depth_topic(cam)} at '
                                    f'{nearest}: {err}') from err
                self.decoded += 1
            out.append(np.stack(frames))
        return out
