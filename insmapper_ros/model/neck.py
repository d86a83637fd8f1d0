"""One-level FPN neck (docs/spec/model.md section 2): 1x1 lateral, 3x3 output conv, no norm."""

from __future__ import annotations

import torch
from torch import nn


class SingleLevelFPN(nn.Module):
    """C5 -> d channels.

    Args:
        in_channels: C5 channels of the backbone (2048 for ResNet-50, 512 for ResNet-18).
        out_channels: d, the embedding width.
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.lateral = nn.Conv2d(in_channels, out_channels, 1)
        self.output = nn.Conv2d(out_channels, out_channels, 3, padding=1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, C5, h, w) -> (B, d, h, w)."""
        return self.output(self.lateral(features))
