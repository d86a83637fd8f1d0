"""Classification and regression heads, one pair per decoder layer (docs/spec/model.md section 2).

Classification runs on the mean of an instance's P point features: [Linear, LayerNorm, ReLU] x2,
Linear -> K, bias initialised for a sigmoid prior of 0.01 (focal-loss convention). Regression runs
per point: [Linear, ReLU] x2, Linear -> 2, an offset in inverse-sigmoid space.

Both heads run in float32 under autocast (:func:`full_precision`): in bf16 (8-bit mantissa) the
refined points ``sigmoid(offset + inverse_sigmoid(reference))`` step in units of 1/256 of the BEV
near 0.5, consecutive points of a line coincide and the direction loss on a zero-length segment
blew the gradient norm up from 58 to 97,636 on one batch (docs/training.md, "Precision").
"""

from __future__ import annotations

import math
from contextlib import AbstractContextManager

import torch
from torch import nn


class ClassificationHead(nn.Module):
    """(B, Q, d) instance features -> (B, Q, K) logits."""

    def __init__(self, embed_dims: int, num_classes: int, prior: float = 0.01) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Linear(embed_dims, embed_dims), nn.LayerNorm(embed_dims), nn.ReLU(inplace=True),
            nn.Linear(embed_dims, embed_dims), nn.LayerNorm(embed_dims), nn.ReLU(inplace=True),
            nn.Linear(embed_dims, num_classes))
        nn.init.constant_(self.layers[-1].bias, -math.log((1.0 - prior) / prior))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, Q, d) -> (B, Q, K) float32 logits."""
        with full_precision(features):
            return self.layers(features.float())


class RegressionHead(nn.Module):
    """(B, L, d) point features -> (B, L, 2) offsets in inverse-sigmoid space."""

    def __init__(self, embed_dims: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Linear(embed_dims, embed_dims), nn.ReLU(inplace=True),
            nn.Linear(embed_dims, embed_dims), nn.ReLU(inplace=True),
            nn.Linear(embed_dims, 2))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, L, d) -> (B, L, 2) float32 offsets."""
        with full_precision(features):
            return self.layers(features.float())


class BevSegmentationHead(nn.Module):
    """Auxiliary BEV segmentation (MapTRv2 aid, off by default): 3x3 conv, ReLU, 1x1 conv."""

    def __init__(self, embed_dims: int, num_classes: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(nn.Conv2d(embed_dims, embed_dims, 3, padding=1),
                                    nn.ReLU(inplace=True), nn.Conv2d(embed_dims, num_classes, 1))

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        """(B, d, Y, X) BEV features -> (B, K_seg, X, Y) logits."""
        return self.layers(bev).transpose(2, 3)


class _CameraConvHead(nn.Module):
    """3x3 conv (no bias), ReLU, 1x1 conv to ``out_channels``, per camera, on the neck features.

    Initialised from a seed drawn inside a forked RNG: the global stream does not move, so a
    model with the head draws every other weight as one without it does. ``seed_salt`` is mixed
    into that seed so that two such heads of one model do not start with the same weights (both
    would draw the same seed from the restored stream).
    """

    def __init__(self, embed_dims: int, out_channels: int, seed_salt: int) -> None:
        super().__init__()
        with torch.random.fork_rng(devices=[]):
            seed = int(torch.randint(0, 1 << 62, (1,))) ^ seed_salt
            torch.default_generator.manual_seed(seed)
            self.layers = nn.Sequential(
                nn.Conv2d(embed_dims, embed_dims, 3, padding=1, bias=False),
                nn.ReLU(inplace=True), nn.Conv2d(embed_dims, out_channels, 1))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, N, d, h, w) neck features -> (B, N, out_channels, h, w) logits."""
        # (B, N, d, h, w) -> (B*N, d, h, w) and back
        return self.layers(features.flatten(0, 1)).unflatten(0, features.shape[:2])


class PvSegmentationHead(_CameraConvHead):
    """Auxiliary perspective-view line segmentation (MapTRv2 ``pv_seg_head``, off by default).

    3x3 conv (no bias), ReLU, 1x1 conv to one foreground channel, per camera, on the neck
    features; trained by ``loss_pv_seg`` (:mod:`insmapper_ros.training.pv_seg`).
    """

    def __init__(self, embed_dims: int) -> None:
        super().__init__(embed_dims, 1, seed_salt=0)


DEPTH_BINS_M = (1.0, 35.0, 0.5)
"""(first, end, width) of the depth bins, metres: MapTRv2's ``dbound`` (68 bins of 0.5 m)."""


def num_depth_bins() -> int:
    """D, the number of depth bins of :data:`DEPTH_BINS_M`."""
    first, end, width = DEPTH_BINS_M
    return round((end - first) / width)


class DepthHead(_CameraConvHead):
    """Auxiliary per-camera depth distribution (MapTRv2's depth supervision, off by default).

    3x3 conv (no bias), ReLU, 1x1 conv to D depth-bin logits per feature cell, on the neck
    features of every camera; trained by ``loss_depth`` (:mod:`insmapper_ros.training.depth`).
    A small stand-in for MapTRv2's ``DepthNet`` (camera-aware SE, residual blocks, ASPP), whose
    depth only supervises here: nothing downstream reads it.
    """

    def __init__(self, embed_dims: int, num_bins: int) -> None:
        super().__init__(embed_dims, num_bins, seed_salt=0x6465707468)  # b'depth'


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """Inverse of the sigmoid, clamped as in Deformable-DETR."""
    x = x.clamp(0.0, 1.0)
    return torch.log(x.clamp(min=eps) / (1.0 - x).clamp(min=eps))


def full_precision(like: torch.Tensor) -> AbstractContextManager:
    """Autocast off on ``like``'s device: the enclosed ops run in their inputs' dtype.

    Cast the inputs with ``.float()`` inside; outside autocast this changes nothing.
    """
    return torch.autocast(like.device.type, enabled=False)
