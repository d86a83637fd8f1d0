"""Single-level multi-scale deformable attention (Deformable-DETR), pure PyTorch.

The ``grid_sample`` reference (bilinear, zero padding, ``align_corners=False``) is the one
implementation (docs/spec/model.md section 2); ``tests/model`` checks it against an explicit
per-point bilinear loop. Sampling locations are normalised to [0, 1] over the value map: x along
its width, y along its height, pixel centres at ``(i + 0.5) / size``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def deformable_sample(value: torch.Tensor, spatial_shape: tuple[int, int],
                      sampling_locations: torch.Tensor,
                      attention_weights: torch.Tensor) -> torch.Tensor:
    """Weighted bilinear sampling of one value level.

    Args:
        value: (B, H_v * W_v, M, D) value per head, flattened row-major (row = y).
        spatial_shape: (H_v, W_v).
        sampling_locations: (B, L, M, S, 2) normalised (x, y) in [0, 1], L queries, S points.
        attention_weights: (B, L, M, S) weights (already softmax-normalised).

    Returns:
        (B, L, M * D) the weighted sums, heads concatenated.
    """
    batch, _, heads, dims = value.shape
    _, queries, _, points, _ = sampling_locations.shape
    height, width = spatial_shape
    # (B, H*W, M, D) -> (B*M, D, H, W)
    value_map = value.permute(0, 2, 3, 1).reshape(batch * heads, dims, height, width)
    # [0, 1] -> [-1, 1]; (B, L, M, S, 2) -> (B*M, L, S, 2)
    grid = (2.0 * sampling_locations - 1.0).permute(0, 2, 1, 3, 4).flatten(0, 1)
    # (B*M, D, L, S)
    sampled = F.grid_sample(value_map, grid.to(value_map.dtype), mode='bilinear',
                            padding_mode='zeros', align_corners=False)
    # (B, L, M, S) -> (B*M, 1, L, S)
    weights = attention_weights.permute(0, 2, 1, 3).reshape(batch * heads, 1, queries, points)
    out = (sampled * weights.to(sampled.dtype)).sum(-1)  # (B*M, D, L)
    # (B*M, D, L) -> (B, L, M*D)
    return out.view(batch, heads * dims, queries).transpose(1, 2).contiguous()


class DeformableAttention(nn.Module):
    """Deformable attention over one feature map, with residual and dropout (mmcv style).

    Args:
        embed_dims: d.
        num_heads: M.
        num_points: S, sampling points per head.
        dropout: dropout on the output before the residual.
    """

    def __init__(self, embed_dims: int, num_heads: int, num_points: int,
                 dropout: float = 0.1) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.num_points = num_points
        self.sampling_offsets = nn.Linear(embed_dims, num_heads * num_points * 2)
        self.attention_weights = nn.Linear(embed_dims, num_heads * num_points)
        self.value_proj = nn.Linear(embed_dims, embed_dims)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.dropout = nn.Dropout(dropout)
        self._reset_parameters()

    def _reset_parameters(self) -> None:
        # Deformable-DETR initialisation: offsets start on a ring of directions, one per head.
        nn.init.zeros_(self.sampling_offsets.weight)
        step = 2.0 * math.pi / self.num_heads
        thetas = torch.arange(self.num_heads, dtype=torch.float32) * step
        grid = torch.stack([thetas.cos(), thetas.sin()], -1)
        grid = grid / grid.abs().max(-1, keepdim=True)[0]
        grid = grid.view(self.num_heads, 1, 2).repeat(1, self.num_points, 1)
        grid = grid * torch.arange(1, self.num_points + 1, dtype=torch.float32).view(1, -1, 1)
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(grid.flatten())
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.zeros_(self.value_proj.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def forward(self, query: torch.Tensor, query_pos: torch.Tensor | None, value: torch.Tensor,
                spatial_shape: tuple[int, int], reference_points: torch.Tensor) -> torch.Tensor:
        """Attend from each query around its reference point.

        Args:
            query: (B, L, d) content; also the residual.
            query_pos: (B, L, d) positional part added for offsets and weights, or None.
            value: (B, H_v * W_v, d) the value map flattened row-major.
            spatial_shape: (H_v, W_v).
            reference_points: (B, L, 2) normalised (x, y) in [0, 1] over the value map.

        Returns:
            (B, L, d) ``query + dropout(attention)``.
        """
        batch, queries, _ = query.shape
        height, width = spatial_shape
        q = query if query_pos is None else query + query_pos
        # (B, H*W, d) -> (B, H*W, M, D)
        v = self.value_proj(value).view(batch, height * width, self.num_heads, -1)
        offsets = self.sampling_offsets(q).view(batch, queries, self.num_heads,
                                                self.num_points, 2)
        weights = self.attention_weights(q).view(batch, queries, self.num_heads, self.num_points)
        weights = weights.softmax(-1)
        # offsets are in value-map cells: normalise by (W, H)
        normaliser = torch.tensor([width, height], dtype=offsets.dtype, device=offsets.device)
        locations = reference_points[:, :, None, None, :] + offsets / normaliser
        out = deformable_sample(v, spatial_shape, locations, weights)
        return query + self.dropout(self.output_proj(out))
