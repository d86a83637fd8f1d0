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
fp32 on CPU; docs/model.md "Fast path"). The gather indexes the value map in its
(B, H*W, M, D) layout (no permuted copy), takes the four corners of all points in one set of
operations, and :class:`DeformableAttention` computes its weights' softmax with
:func:`last_axis_softmax` there.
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
    device = value.device
    count = batch * queries * heads * points  # N sampling points, row-major over (B, L, M, S)
    with full_precision(value):
        # (B, H*W, M, D) -> (B*H*W*M, D): row (b * H*W + y * W + x) * M + m, no copy
        table = value.to(dtype).reshape(batch * height * width * heads, dims)
        # (B, L, M, S, 2) -> (2, N): an x and a y plane, so that no operation below runs
        # along an axis of 2 or 4 entries (CPU kernels vectorise along the last axis)
        xy = sampling_locations.reshape(count, 2).t().to(dtype).contiguous()
        size = torch.tensor([[width], [height]], device=device)  # (2, 1)
        # align_corners=False: pixel x covers [x, x + 1) of loc * size, centre at x + 0.5
        xy = xy * size.to(dtype) - 0.5
        low = xy.floor()
        frac = xy - low
        # (2, 2, N): the low and high neighbour (first axis) along x and y (second axis)
        cells = low.long() + torch.arange(2, device=device).view(2, 1, 1)
        inside = (cells >= 0) & (cells < size)
        # bilinear weight of each neighbour along each axis, 0 outside the map (zero padding)
        axis_weights = torch.stack([1.0 - frac, frac]) * inside
        cells = torch.minimum(cells.clamp_(min=0), size - 1)
        # (N,) first table row of each point's (sample, head): b * H*W*M + m
        first = (torch.arange(batch, device=device).view(batch, 1, 1, 1) * (height * width * heads)
                 + torch.arange(heads, device=device).view(1, 1, heads, 1))
        first = first.expand(batch, queries, heads, points).reshape(count)
        # (2 dy, 2 dx, N) table rows and weights of the four corners
        rows = (cells[:, 1] * (width * heads) + first)[:, None] + cells[None, :, 0] * heads
        corner_weights = axis_weights[None, :, 0] * axis_weights[:, None, 1]  # wx * wy
        corner_weights = corner_weights * attention_weights.to(dtype).reshape(count)
        # (2, 2, N) -> (N, 4) -> (B*L*M, S*4) bags, the corners of each point in turn
        bags = batch * queries * heads
        out = F.embedding_bag(rows.view(4, count).t().reshape(bags, points * 4), table,
                              per_sample_weights=corner_weights.view(4, count).t().reshape(
                                  bags, points * 4), mode='sum')
    # (B*L*M, D) -> (B, L, M*D)
    return out.view(batch, queries, heads * dims).to(value.dtype)


def last_axis_softmax(logits: torch.Tensor) -> torch.Tensor:
    """``logits.softmax(-1)`` in float32 (float64 stays), for a short last axis.

    PyTorch's CPU softmax over a last axis of a few entries (the 4 or 15 weights of an
    attention head) runs 3-7x slower than over the first axis of the transposed
    (T, rest) copy, which vectorises across the rows; this computes that one and returns its
    transposed view.

    Args:
        logits: (..., T).

    Returns:
        (..., T) float32 softmax over the last axis (a non-contiguous view).
    """
    length = logits.shape[-1]
    dtype = torch.promote_types(logits.dtype, torch.float32)
    # (..., T) -> (T, rest), one copy
    flat = torch.empty(length, logits.numel() // length, dtype=dtype, device=logits.device)
    flat.copy_(logits.reshape(-1, length).t())
    with full_precision(logits):
        return flat.softmax(0).t().view(logits.shape)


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
        logits = self.attention_weights(q).view(batch, queries, self.num_heads,
                                                self.num_points)
        # offsets are in value-map cells: normalise by (W, H)
        normaliser = torch.tensor([width, height], dtype=offsets.dtype, device=offsets.device)
        locations = reference_points[:, :, None, None, :] + offsets / normaliser
        if needs_reference_kernel(v, locations, logits):
            out = deformable_sample_grid(v, spatial_shape, locations, logits.softmax(-1))
        else:
            out = deformable_sample_gather(v, spatial_shape, locations,
                                           last_axis_softmax(logits))
        return query + self.dropout(self.output_proj(out))
