"""Classification and regression heads, one pair per decoder layer (docs/spec/model.md section 2).

Classification runs on the mean of an instance's P point features: [Linear, LayerNorm, ReLU] x2,
Linear -> K, bias initialised for a sigmoid prior of 0.01 (focal-loss convention). Regression runs
per point: [Linear, ReLU] x2, Linear -> 2, an offset in inverse-sigmoid space.
"""

from __future__ import annotations

import math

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
        """(B, Q, d) -> (B, Q, K)."""
        return self.layers(features)


class RegressionHead(nn.Module):
    """(B, L, d) point features -> (B, L, 2) offsets in inverse-sigmoid space."""

    def __init__(self, embed_dims: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Linear(embed_dims, embed_dims), nn.ReLU(inplace=True),
            nn.Linear(embed_dims, embed_dims), nn.ReLU(inplace=True),
            nn.Linear(embed_dims, 2))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, L, d) -> (B, L, 2)."""
        return self.layers(features)


class BevSegmentationHead(nn.Module):
    """Auxiliary BEV segmentation (MapTRv2 aid, off by default): 3x3 conv, ReLU, 1x1 conv."""

    def __init__(self, embed_dims: int, num_classes: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(nn.Conv2d(embed_dims, embed_dims, 3, padding=1),
                                    nn.ReLU(inplace=True), nn.Conv2d(embed_dims, num_classes, 1))

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        """(B, d, Y, X) BEV features -> (B, K_seg, X, Y) logits."""
        return self.layers(bev).transpose(2, 3)


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """Inverse of the sigmoid, clamped as in Deformable-DETR."""
    x = x.clamp(0.0, 1.0)
    return torch.log(x.clamp(min=eps) / (1.0 - x).clamp(min=eps))
