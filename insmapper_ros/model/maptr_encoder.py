"""MapTR's two BEV-encoder pieces that InsMapper's GKT encoder lacks (the ``maptr_*`` presets).

Both follow hustvl/MapTR at commit a6872d8 (MIT), inference path, single frame:

- :class:`TemporalSelfAttention` (``bevformer/modules/temporal_self_attention.py``) with no
  previous BEV: its value is the BEV query stacked twice (``torch.stack([query, query], 1)``),
  its offsets and weights come from ``cat([bev, bev + pos], -1)`` (2d wide), each of the two
  copies is sampled with its own offsets and weights (softmax over the points of one copy) and
  the two results are averaged before ``output_proj``. With one frame both copies hold the same
  values, so the value projection is computed once; the arithmetic is otherwise MapTR's.
- :class:`CanBusMLP` (``maptr/modules/transformer.py``, ``can_bus_mlp``): Linear(18, d/2),
  ReLU, Linear(d/2, d), ReLU, LayerNorm(d), added to every BEV query.

The can_bus vector (18 values, nuScenes ``get_data_info``): ego2global translation (3),
ego2global rotation quaternion w, x, y, z (4), acceleration (3), rotation rate (3), velocity
(3), yaw in rad in [0, 2 pi), yaw in deg. MapTR's ``forward_test`` zeroes entries 0-2 and 17
when there is no previous BEV (:func:`single_frame_can_bus`); the BEV shift it computes from
them is used only with a previous BEV, so it has no effect here.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from insmapper_ros.model.deformable_attention import deformable_sample

CAN_BUS_SIZE = 18
_SINGLE_FRAME_ZEROED = (0, 1, 2, 17)


def single_frame_can_bus(can_bus: np.ndarray) -> np.ndarray:
    """MapTR's single-frame can_bus: entries 0-2 (ego position) and 17 (yaw deg) set to zero.

    Args:
        can_bus: (18,) the vector as nuScenes' ``get_data_info`` fills it.

    Returns:
        (18,) float64, the vector as ``can_bus_mlp`` sees it.
    """
    out = np.array(can_bus, dtype=np.float64).reshape(-1)
    if out.shape != (CAN_BUS_SIZE,):
        raise ValueError(f'can_bus must have {CAN_BUS_SIZE} values, got {out.shape}')
    out[list(_SINGLE_FRAME_ZEROED)] = 0.0
    return out


class CanBusMLP(nn.Sequential):
    """(B, 18) can_bus -> (B, d), MapTR's ``can_bus_mlp`` with ``can_bus_norm``."""

    num_values = CAN_BUS_SIZE

    def __init__(self, embed_dims: int) -> None:
        super().__init__(nn.Linear(CAN_BUS_SIZE, embed_dims // 2), nn.ReLU(inplace=True),
                         nn.Linear(embed_dims // 2, embed_dims), nn.ReLU(inplace=True))
        self.add_module('norm', nn.LayerNorm(embed_dims))


class TemporalSelfAttention(nn.Module):
    """MapTR's TemporalSelfAttention with no previous BEV (a queue of two identical copies).

    Args:
        embed_dims: d.
        num_heads: M (MapTR 8).
        num_points: S per head and copy (MapTR 4).
        dropout: dropout on the output before the residual.
    """

    queue = 2

    def __init__(self, embed_dims: int, num_heads: int, num_points: int,
                 dropout: float = 0.1) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.num_points = num_points
        # MapTR layout of the outputs: (M, queue, levels = 1, S, 2) and (M, queue, S)
        self.sampling_offsets = nn.Linear(self.queue * embed_dims,
                                          num_heads * self.queue * num_points * 2)
        self.attention_weights = nn.Linear(self.queue * embed_dims,
                                           num_heads * self.queue * num_points)
        self.value_proj = nn.Linear(embed_dims, embed_dims)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.dropout = nn.Dropout(dropout)
        self._reset_parameters()

    def _reset_parameters(self) -> None:
        # MapTR's init_weights: a ring of directions per head, scaled by the point index
        nn.init.zeros_(self.sampling_offsets.weight)
        thetas = torch.arange(self.num_heads, dtype=torch.float32) * (2.0 * math.pi
                                                                       / self.num_heads)
        grid = torch.stack([thetas.cos(), thetas.sin()], -1)
        grid = (grid / grid.abs().max(-1, keepdim=True)[0]).view(self.num_heads, 1, 1, 2)
        grid = grid.repeat(1, self.queue, self.num_points, 1)
        grid = grid * torch.arange(1, self.num_points + 1, dtype=torch.float32).view(1, 1, -1, 1)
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
        """Self-attention of the BEV on itself (the :class:`DeformableAttention` signature).

        Args:
            query: (B, L, d) BEV queries (also the residual and, stacked twice, the value).
            query_pos: (B, L, d) BEV positional encoding, or None.
            value: (B, L, d) must be ``query`` (single frame).
            spatial_shape: (Y, X) of the BEV.
            reference_points: (B, L, 2) normalised cell centres (x, y).

        Returns:
            (B, L, d) ``query + dropout(output_proj(mean over the two copies))``.
        """
        batch, queries, _ = query.shape
        height, width = spatial_shape
        q = query if query_pos is None else query + query_pos
        q = torch.cat([value, q], -1)  # MapTR: cat([value[:bs], query + pos], -1)
        # (B, L, d) -> (B, L, M, D); both copies of the value are the same tensor
        v = self.value_proj(value).view(batch, queries, self.num_heads, -1)
        # (B, L, M, queue, S, 2) and softmax over the S points of each copy
        offsets = self.sampling_offsets(q).view(batch, queries, self.num_heads, self.queue,
                                                self.num_points, 2)
        weights = self.attention_weights(q).view(batch, queries, self.num_heads, self.queue,
                                                 self.num_points).softmax(-1)
        normaliser = torch.tensor([width, height], dtype=offsets.dtype, device=offsets.device)
        copies = []
        for copy in range(self.queue):
            locations = reference_points[:, :, None, None, :] + offsets[:, :, :, copy] / normaliser
            copies.append(deformable_sample(v, spatial_shape, locations, weights[:, :, :, copy]))
        out = torch.stack(copies, -1).mean(-1)  # (B, L, d), MapTR's mean over the queue
        return query + self.dropout(self.output_proj(out))
