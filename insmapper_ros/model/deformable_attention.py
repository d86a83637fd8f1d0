"""Single-level multi-scale deformable attention (Deformable-DETR), pure PyTorch.

The sampling is bilinear with zero padding and ``align_corners=False`` (docs/spec/model.md
section 2); ``tests/model`` checks both kernels below against an explicit per-point bilinear
loop. Sampling locations are normalised to [0, 1] over the value map: x along
its width, y along its height, pixel centres at ``(i + 0.5) / size``.

Two kernels compute it (:func:`deformable_sample` picks one): the ``grid_sample`` reference,
used whenever autograd records (training) or the model is traced (ONNX export: GridSample is an
ONNX operator), and :func:`deformable_sample_gather`, the same bilinear sum as one
``embedding_bag`` (gather the four corners of every point, weighted by bilinear x attention
weight) in float32 also under autocast, used at inference. On this project's CPU the gather is
3-8x faster than ``grid_sample`` + weighted sum (bf16 ``grid_sample`` is about 2.5x slower than
fp32 on CPU; docs/model.md "Fast path").
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from insmapper_ros.model.heads import full_precision


def needs_reference_kernel(*inputs: torch.Tensor) -> bool:
    """Whether a kernel must run its reference form: autograd records or a trace is taken.

    The ``embedding_bag`` kernels (:func:`deformable_sample_gather`, the GKT's
    :meth:`~insmapper_ros.model.gkt.GatherPlan.bags`) serve inference only: training keeps the
    kernel it was trained and tested with, and the ONNX exporter needs ``GridSample``.
    """
    needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in inputs)
    return needs_grad or torch.jit.is_tracing() or torch.onnx.is_in_onnx_export()


def deformable_sample(value: torch.Tensor, spatial_shape: tuple[int, int],
                      sampling_locations: torch.Tensor,
                      attention_weights: torch.Tensor) -> torch.Tensor:
    """Weighted bilinear sampling of one value level.

    Runs :func:`deformable_sample_gather` when no gradient is recorded for any input and the
    call is not being traced or exported, else the ``grid_sample`` reference
    :func:`deformable_sample_grid`; both compute the same sum.

    Args:
        value: (B, H_v * W_v, M, D) value per head, flattened row-major (row = y).
        spatial_shape: (H_v, W_v).
        sampling_locations: (B, L, M, S, 2) normalised (x, y) in [0, 1], L queries, S points.
        attention_weights: (B, L, M, S) weights (already softmax-normalised).

    Returns:
        (B, L, M * D) the weighted sums, heads concatenated, in ``value``'s dtype.
    """
    if needs_reference_kernel(value, sampling_locations, attention_weights):
        return deformable_sample_grid(value, spatial_shape, sampling_locations,
                                      attention_weights)
    return deformable_sample_gather(value, spatial_shape, sampling_locations, attention_weights)


def deformable_sample_grid(value: torch.Tensor, spatial_shape: tuple[int, int],
                           sampling_locations: torch.Tensor,
                           attention_weights: torch.Tensor) -> torch.Tensor:
    """Weighted bilinear sampling of one value level, the ``grid_sample`` reference.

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


def deformable_sample_gather(value: torch.Tensor, spatial_shape: tuple[int, int],
                             sampling_locations: torch.Tensor,
                             attention_weights: torch.Tensor) -> torch.Tensor:
    """:func:`deformable_sample_grid` as one ``embedding_bag``, in float32 (or float64).

    Every (query, head) is a bag of its S points x 4 bilinear corners: the corner's row of the
    flattened value map, weighted by its bilinear weight times the point's attention weight; a
    corner outside the map has weight 0 (zero padding). Float32 for bf16 / fp16 inputs and
    under autocast (the result is cast back to ``value``'s dtype), float64 for float64.
    :func:`deformable_sample` uses it only where no gradient is recorded.

    Args:
        value: (B, H_v * W_v, M, D) value per head, flattened row-major (row = y).
        spatial_shape: (H_v, W_v).
        sampling_locations: (B, L, M, S, 2) normalised (x, y) in [0, 1], L queries, S points.
        attention_weights: (B, L, M, S) weights (already softmax-normalised).

    Returns:
        (B, L, M * D) the weighted sums, heads concatenated, in ``value``'s dtype.
    """
    batch, _, heads, dims = value.shape
    _, queries, _, points, _ = sampling_locations.shape
    height, width = spatial_shape
    dtype = torch.promote_types(value.dtype, torch.float32)  # bf16 / fp16 -> float32
    with full_precision(value):
        # (B, H*W, M, D) -> (B*M*H*W, D): row (b * M + m) * H*W + y * W + x
        table = value.to(dtype).permute(0, 2, 1, 3).reshape(batch * heads * height * width, dims)
        # align_corners=False: pixel x covers [x, x + 1) of loc * size, centre at x + 0.5
        scale = torch.tensor([width, height], dtype=dtype, device=value.device)
        xy = sampling_locations.to(dtype) * scale - 0.5  # (B, L, M, S, 2)
        corner = xy.floor()
        frac = xy - corner
        corner = corner.long()
        x0, y0, fx, fy = corner[..., 0], corner[..., 1], frac[..., 0], frac[..., 1]
        # (B, 1, M, 1) first table row of each (sample, head)
        base = (torch.arange(batch, device=value.device)[:, None, None, None] * heads
                + torch.arange(heads, device=value.device)[None, None, :, None]) * (height * width)
        weights = attention_weights.to(dtype)
        rows, row_weights = [], []
        for dy, wy in ((0, 1.0 - fy), (1, fy)):
            for dx, wx in ((0, 1.0 - fx), (1, fx)):
                x, y = x0 + dx, y0 + dy
                inside = (x >= 0) & (x < width) & (y >= 0) & (y < height)
                rows.append(base + y.clamp(0, height - 1) * width + x.clamp(0, width - 1))
                row_weights.append(wx * wy * weights * inside)
        # 4 x (B, L, M, S) -> (B*L*M, S*4) bags
        rows = torch.stack(rows, -1).view(batch * queries * heads, points * 4)
        row_weights = torch.stack(row_weights, -1).view(batch * queries * heads, points * 4)
        out = F.embedding_bag(rows, table, per_sample_weights=row_weights, mode='sum')
    # (B*L*M, D) -> (B, L, M*D)
    return out.view(batch, queries, heads * dims).to(value.dtype)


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
