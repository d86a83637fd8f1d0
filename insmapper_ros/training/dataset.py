"""Training samples from bags: the decoded-frame cache plus augmentation and targets.

:class:`BagDataset` is a :class:`~insmapper_ros.bags.frame_cache.FrameCache` (each bag's camera
sets decoded once, resized to the model input, optionally cached on disk; docs/spec/data.md
section 5) that also builds model-ready samples.

A sample (:meth:`BagDataset.sample`) applies the optional photometric distortion to the
cached uint8 images, normalises and pads them (``preprocess_frame``: resizing is then the
identity) and builds the permutation targets (:meth:`Targets.from_elements`). All randomness
comes from the per-sample seed the caller passes.

With ``aux.depth_weight`` > 0 the bags' rendered depth images (``make-worlds --depth``) are
read once per bag when its first sample is built (:class:`~insmapper_ros.training.depth.
BagDepth`, cached next to the frames under ``<cache_dir>/depth``; validation, which reads the
frames only, never needs them) and each sample maps them onto the neck's feature grid through
the sample's own image -> input mapping (:func:`~insmapper_ros.training.depth.depth_targets`).

Shape letters: N cameras, H/W padded model input, G GT instances.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from insmapper_ros.bags.frame_cache import FrameCache
from insmapper_ros.model.config import ModelConfig
from insmapper_ros.model.postprocess import bev_range_of
from insmapper_ros.model.preprocess import preprocess_frame
from insmapper_ros.training.augment import photometric_distortion
from insmapper_ros.training.bev_seg import rasterise_elements
from insmapper_ros.training.depth import BagDepth, depth_targets, input_from_image
from insmapper_ros.training.pv_seg import rasterise_pv
from insmapper_ros.training.targets import Targets

__all__ = ['BagDataset', 'Sample', 'collate']


@dataclass
class Sample:
    """One model-ready sample.

    Attributes:
        images: (N, 3, H, W) float32 normalised, padded.
        projections: (N, 4, 4) float32 base_link -> input pixels.
        targets: the permutation targets.
        index: dataset index of the frame.
        bev_mask: (K_seg, X, Y) float32 0/1 rasterised GT when the model config has the
            auxiliary BEV segmentation head (``aux.bev_seg_classes`` > 0), else None.
        pv_mask: (N, 1, h, w) float32 0/1 GT lines projected into every camera on the neck's
            feature grid when the model config has the perspective-view segmentation aid
            (``aux.pv_seg_weight`` > 0, :func:`~insmapper_ros.training.pv_seg.rasterise_pv`),
            else None.
        depth: (N, h, w) float32 target depth per cell of the neck's feature grid, metres,
            0 = none, when the model config has the depth aid (``aux.depth_weight`` > 0,
            :func:`~insmapper_ros.training.depth.depth_targets`), else None.
    """

    images: torch.Tensor
    projections: torch.Tensor
    targets: Targets
    index: int
    bev_mask: torch.Tensor | None = None
    pv_mask: torch.Tensor | None = None
    depth: torch.Tensor | None = None


def collate(samples: Sequence[Sample]) -> tuple[torch.Tensor, torch.Tensor, list[Targets]]:
    """Stack samples: images (B, N, 3, H, W), projections (B, N, 4, 4), B targets."""
    return (torch.stack([s.images for s in samples]),
            torch.stack([s.projections for s in samples]), [s.targets for s in samples])


class BagDataset(FrameCache):
    """Frames of one or more bags for a model input size, decoded once, as training samples.

    Takes the arguments of :class:`~insmapper_ros.bags.frame_cache.FrameCache` (bags, model
    config, optional cache folder and progress callback) and raises what it raises; with
    ``aux.depth_weight`` > 0 :meth:`sample` also raises what
    :class:`~insmapper_ros.training.depth.BagDepth` raises (a bag without depth images).
    """

    def __init__(self, bags: Sequence[str | Path], config: ModelConfig,
                 cache_dir: str | Path | None = None,
                 progress: Callable[[int], None] | None = None,
                 reduced_decode: bool = False) -> None:
        super().__init__(bags, config, cache_dir, progress, reduced_decode)
        self._depth: dict[str, BagDepth] = {}  # bag path -> its depth, read on demand

    @property
    def decoded_depth_images(self) -> int:
        """Depth images decoded from the bags so far (0 when all came from the cache)."""
        return sum(depth.decoded for depth in self._depth.values())

    def _bag_depth(self, index: int) -> tuple[BagDepth, int]:
        """Frame ``index``'s bag depth and the frame's index within that bag.

        A bag's depth is read (or taken from the cache) on first use; a bag listed twice is read
        once.
        """
        b, f = self._index[index]
        frames = self._bags[b]
        if frames.bag not in self._depth:
            self._depth[frames.bag] = BagDepth(frames.bag, [int(t) for t in frames.stamps_ns],
                                               self.cache_dir)
        return self._depth[frames.bag], f

    def sample(self, index: int, seed: int | None = None, photometric: bool = False,
               image_seed: int | None = None) -> Sample:
        """A model-ready sample of frame ``index``.

        Args:
            index: frame index.
            seed: seed of this sample's augmentation and polygon-shift subset; None: no
                augmentation, shift subsets from ``default_rng(0)``.
            photometric: apply :func:`photometric_distortion` to every camera (needs a seed).
            image_seed: when given, the photometric distortion draws from its own generator
                seeded with it (one of a frame's fixed variants, for the feature cache) and
                ``seed`` only drives the shift subsets.
        """
        frame = self.frame(index)
        rng = np.random.default_rng(0 if seed is None else seed)
        images = [np.asarray(im) for im in frame.images]
        if photometric and image_seed is not None:
            image_rng = np.random.default_rng(image_seed)
            images = [photometric_distortion(im, image_rng) for im in images]
        elif photometric and seed is not None:
            images = [photometric_distortion(im, rng) for im in images]
        image_t, projections = preprocess_frame(images, frame.intrinsics,
                                                frame.base_from_optical, self.config.input)
        num_points = self.config.queries.num_points
        targets = Targets.from_elements(frame.ground_truth, n_points=num_points,
                                        max_shifts=max(num_points - 1, 2), rng=rng,
                                        bev_range=bev_range_of(self.config.bev_range_m))
        bev_mask = None
        aux, vt = self.config.aux, self.config.view_transform
        if aux.bev_seg_classes:
            bev_mask = torch.from_numpy(rasterise_elements(
                frame.ground_truth, aux.bev_seg_classes, vt.bev_x, vt.bev_y,
                bev_range_of(self.config.bev_range_m)))
        pv_mask = None
        if aux.pv_seg_weight:
            pv_mask = torch.from_numpy(rasterise_pv(
                frame.ground_truth, projections.numpy(), tuple(image_t.shape[-2:]),
                self.config.backbone.out_stride))
        depth = None
        if aux.depth_weight:
            bag_depth, in_bag = self._bag_depth(index)
            mapping = input_from_image(projections.numpy(), frame.base_from_optical,
                                       bag_depth.intrinsics)
            depth = torch.from_numpy(depth_targets(
                bag_depth.depths_m(in_bag), bag_depth.images_hw, mapping,
                tuple(image_t.shape[-2:]), self.config.backbone.out_stride))
        return Sample(image_t, projections, targets, index, bev_mask, pv_mask, depth)
