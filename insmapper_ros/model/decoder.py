"""Map decoder with iterative point refinement (docs/spec/model.md section 2 "decoder", 3.3).

Each layer (post-norm): self-attention over all Q*P queries -> deformable cross-attention on the
BEV -> inner-instance feature aggregation -> FFN; the aggregation moves before the
cross-attention with ``aggregation_position = 'before_cross'`` and is absent with ``off``.
The self-attention can instead run across the Q instances at each point index (and, MapTRv2's
``decoupled``, then within each instance): ``decoder.self_attention``.
After each layer its regression head adds an offset to the inverse-sigmoid of the current
reference points; the sigmoid of that is the layer's prediction and, detached, the next layer's
reference (MapTR / Deformable-DETR box refinement).
"""

from __future__ import annotations

import torch
from torch import nn

from insmapper_ros.errors import ConfigError
from insmapper_ros.model.aggregation import FeatureAggregation, attend_grouped
from insmapper_ros.model.config import DECODER_SELF_ATTENTIONS
from insmapper_ros.model.deformable_attention import DeformableAttention
from insmapper_ros.model.heads import RegressionHead, full_precision, inverse_sigmoid


class DecoderLayer(nn.Module):
    """One decoder layer.

    Args:
        embed_dims: d.
        ffn_dims: FFN hidden width.
        num_heads: heads of every attention.
        num_points: sampling points per head of the cross-attention.
        aggregation: a :class:`FeatureAggregation` or None (``off``).
        aggregation_before_cross: place the aggregation before the cross-attention.
        dropout: dropout.
        self_attn_heads: heads of the self-attention when they differ from ``num_heads``
            (MapTR-nano: 4 self-attention heads, 8 cross-attention heads); 0 = ``num_heads``.
        self_attn_weight_dropout: apply ``dropout`` to the self-attention weights too (False:
            PyTorch's fused attention kernel runs in training).
        self_attention: ``full`` (all Q*P queries), ``across_instances`` (the Q instances at
            each point index) or ``decoupled`` (across instances, then within each instance
            over its P points with ``self_attn_intra``; MapTRv2).
        points_per_instance: P, needed by ``across_instances`` and ``decoupled``.
    """

    def __init__(self, embed_dims: int, ffn_dims: int, num_heads: int, num_points: int,
                 aggregation: FeatureAggregation | None, aggregation_before_cross: bool,
                 dropout: float, self_attn_heads: int = 0,
                 self_attn_weight_dropout: bool = True, self_attention: str = 'full',
                 points_per_instance: int = 0) -> None:
        super().__init__()
        if self_attention not in DECODER_SELF_ATTENTIONS:
            raise ConfigError(f'decoder self-attention {self_attention!r} is not one of '
                              f'{DECODER_SELF_ATTENTIONS}')
        if self_attention != 'full' and points_per_instance <= 0:
            raise ConfigError(f'decoder self-attention {self_attention!r} needs the points per '
                              f'instance, got {points_per_instance!r}')
        self.self_attention = self_attention
        self.points_per_instance = points_per_instance
        attn_dropout = dropout if self_attn_weight_dropout else 0.0
        self.self_attn = nn.MultiheadAttention(embed_dims, self_attn_heads or num_heads,
                                               dropout=attn_dropout, batch_first=True)
        self.self_dropout = nn.Dropout(dropout)
        self.norm_self = nn.LayerNorm(embed_dims)
        self.self_attn_intra = self.norm_self_intra = None
        if self_attention == 'decoupled':
            self.self_attn_intra = nn.MultiheadAttention(
                embed_dims, self_attn_heads or num_heads, dropout=attn_dropout,
                batch_first=True)
            self.norm_self_intra = nn.LayerNorm(embed_dims)
        self.cross_attn = DeformableAttention(embed_dims, num_heads, num_points, dropout)
        self.norm_cross = nn.LayerNorm(embed_dims)
        self.aggregation = aggregation
        self.aggregation_before_cross = aggregation_before_cross
        self.norm_aggregation = nn.LayerNorm(embed_dims) if aggregation is not None else None
        self.ffn = nn.Sequential(nn.Linear(embed_dims, ffn_dims), nn.ReLU(inplace=True),
                                 nn.Dropout(dropout), nn.Linear(ffn_dims, embed_dims),
                                 nn.Dropout(dropout))
        self.norm_ffn = nn.LayerNorm(embed_dims)

    def _self_attend(self, content: torch.Tensor, query_pos: torch.Tensor) -> torch.Tensor:
        """The self-attention block(s) with residual and norm, (B, Q*P, d) -> (B, Q*P, d)."""
        batch, total, dims = content.shape
        qk = content + query_pos
        if self.self_attention == 'full':
            # (B, Q*P, d) -> (B, Q*P, 1, d): one sequence of all Q*P queries
            attn = attend_grouped(self.self_attn, qk[:, :, None], content[:, :, None])
            return self.norm_self(content + self.self_dropout(attn.reshape(batch, total, dims)))
        points = self.points_per_instance
        instances = total // points
        # (B, Q*P, d) -> (B, Q, P, d): one sequence of the Q instances per point index
        attn = attend_grouped(self.self_attn, qk.view(batch, instances, points, dims),
                              content.view(batch, instances, points, dims))
        content = self.norm_self(content + self.self_dropout(attn.reshape(batch, total, dims)))
        if self.self_attn_intra is None:
            return content
        # (B, Q*P, d) -> (B*Q, P, 1, d): one sequence of its P points per instance
        qk = (content + query_pos).view(batch * instances, points, 1, dims)
        attn = attend_grouped(self.self_attn_intra, qk,
                              content.view(batch * instances, points, 1, dims))
        return self.norm_self_intra(content + self.self_dropout(attn.reshape(batch, total,
                                                                            dims)))

    def _aggregate(self, content: torch.Tensor, query_pos: torch.Tensor) -> torch.Tensor:
        if self.aggregation is None:
            return content
        return self.norm_aggregation(self.aggregation(content, query_pos))

    def forward(self, content: torch.Tensor, query_pos: torch.Tensor, bev: torch.Tensor,
                bev_shape: tuple[int, int], reference_points: torch.Tensor) -> torch.Tensor:
        """Update the query content.

        Args:
            content: (B, Q*P, d).
            query_pos: (B, Q*P, d).
            bev: (B, Y*X, d) BEV features, row-major over y.
            bev_shape: (Y, X).
            reference_points: (B, Q*P, 2) normalised (x_norm, y_norm).

        Returns:
            (B, Q*P, d).
        """
        content = self._self_attend(content, query_pos)
        if self.aggregation_before_cross:
            content = self._aggregate(content, query_pos)
        content = self.norm_cross(self.cross_attn(content, query_pos, bev, bev_shape,
                                                  reference_points))
        if not self.aggregation_before_cross:
            content = self._aggregate(content, query_pos)
        return self.norm_ffn(content + self.ffn(content))


class MapDecoder(nn.Module):
    """Stack of decoder layers with iterative refinement.

    Args:
        layers: the decoder layers.
        reg_heads: one regression head per layer.
    """

    def __init__(self, layers: list[DecoderLayer], reg_heads: list[RegressionHead]) -> None:
        super().__init__()
        assert len(layers) == len(reg_heads)
        self.layers = nn.ModuleList(layers)
        self.reg_heads = nn.ModuleList(reg_heads)

    def forward(self, content: torch.Tensor, query_pos: torch.Tensor, bev: torch.Tensor,
                bev_shape: tuple[int, int],
                reference_points: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Run all layers.

        Args:
            content: (B, Q*P, d) content part of the queries.
            query_pos: (B, Q*P, d) positional part.
            bev: (B, Y*X, d).
            bev_shape: (Y, X).
            reference_points: (B, Q*P, 2) initial normalised references.

        Returns:
            per layer: the (B, Q*P, d) features and the (B, Q*P, 2) normalised points.
        """
        features, points = [], []
        for layer, reg_head in zip(self.layers, self.reg_heads, strict=True):
            content = layer(content, query_pos, bev, bev_shape, reference_points)
            with full_precision(content):  # float32 under autocast (see heads.py)
                new_points = (reg_head(content)
                              + inverse_sigmoid(reference_points.float())).sigmoid()
            features.append(content)
            points.append(new_points)
            reference_points = new_points.detach()
        return features, points
