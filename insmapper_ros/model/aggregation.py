"""Inner-instance feature aggregation (paper section 4.4, Fig. 8; docs/spec/model.md 3.3).

A self-attention over all Q*P decoder queries whose mask is block-diagonal: a query attends only
to the P queries of its own instance. Because the mask is block-diagonal it is computed as an
attention over each instance's P queries (reshape (B, Q*P, d) -> (B*Q, P, d)), which is the same
attention at a fraction of the cost. Random blocking (training only) removes each off-diagonal
same-instance entry with probability epsilon; the diagonal is never blocked, so no row is empty.
One mask is drawn per instance and sample, shared by the heads **[our choice]**.

Modes: ``inner`` (the paper's module, epsilon 0 allowed) and ``vanilla`` (the same attention
unmasked over all Q*P queries, the paper's ablation). ``off`` builds no module.

Inference kernel (:func:`attend_grouped`, shared with the decoder's self-attention): without
dropout, mask or recorded gradients the attention is computed from the ``nn.MultiheadAttention``
weights with one q/k projection on the (B, L, d) queries as they are laid out, the per-head
sequences made by a permuted view (no gathered copy of the inputs) and
``scaled_dot_product_attention``. ``nn.MultiheadAttention`` itself transposes batch-first
inputs and, for a transposed 3-D input, runs each projection as a batched matmul over a copy of
the weight expanded to every sequence (docs/model.md "`small_lite`: decoder and view-transform
kernels").
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from insmapper_ros.errors import ConfigError
from insmapper_ros.model.deformable_attention import needs_reference_kernel


def attend_grouped(attn: nn.MultiheadAttention, qk: torch.Tensor,
                   value: torch.Tensor) -> torch.Tensor:
    """``attn(q, q, v)`` over the middle axis of (S0, L, S1, d) groups of queries.

    Every (s0, s1) is one sequence of L queries: (B, L, 1, d) is a plain attention over L,
    (B, Q, P, d) one across the Q instances at each point index. Uses :func:`_packed_attention`
    where :func:`can_pack` allows, else ``attn`` on the sequences gathered into
    (S0 * S1, L, d); both give the same result.

    Args:
        attn: a batch-first ``nn.MultiheadAttention`` (query = key).
        qk: (S0, L, S1, d) queries and keys (content + positional part).
        value: (S0, L, S1, d) values.

    Returns:
        (S0, L, S1, d) the attention output (after ``attn.out_proj``), in autocast's dtype.
    """
    if can_pack(attn, qk, value):
        return _packed_attention(attn, qk, value)
    outer, length, inner, dims = qk.shape

    def gathered(x: torch.Tensor) -> torch.Tensor:
        # (S0, L, S1, d) -> (S0 * S1, L, d): one sequence per (s0, s1)
        return x.transpose(1, 2).reshape(outer * inner, length, dims)

    seq = gathered(qk)
    out = attn(seq, seq, gathered(value), need_weights=False)[0]
    # (S0 * S1, L, d) -> (S0, L, S1, d)
    return out.view(outer, inner, length, dims).transpose(1, 2)


def can_pack(attn: nn.MultiheadAttention, *inputs: torch.Tensor) -> bool:
    """Whether :func:`_packed_attention` may replace ``attn``: no dropout, gradient or trace.

    The reference (``nn.MultiheadAttention``) runs in training mode with attention dropout,
    whenever autograd records and when the model is traced (ONNX export).
    """
    return (attn.batch_first and attn._qkv_same_embed_dim and attn.bias_k is None
            and not (attn.training and attn.dropout > 0.0)
            and not needs_reference_kernel(attn.in_proj_weight, *inputs))


def _packed_attention(attn: nn.MultiheadAttention, qk: torch.Tensor,
                      value: torch.Tensor) -> torch.Tensor:
    """:func:`attend_grouped` from ``attn``'s weights: one q/k projection, permuted views.

    Projections are per query, so they run on the (S0, L, S1, d) layout as it is; the heads'
    sequences are views of the projections.
    """
    outer, length, inner, dims = qk.shape
    heads = attn.num_heads
    weight, bias = attn.in_proj_weight, attn.in_proj_bias
    qk_bias, v_bias = (None, None) if bias is None else (bias[:2 * dims], bias[2 * dims:])
    # (S0, L, S1, 2d) -> (2, S0, S1, M, L, D) -> 2 x (S0 * S1, M, L, D)
    q_k = F.linear(qk, weight[:2 * dims], qk_bias).view(outer, length, inner, 2, heads, -1)
    q_k = q_k.permute(3, 0, 2, 4, 1, 5).reshape(2, outer * inner, heads, length, -1)
    # (S0, L, S1, d) -> (S0 * S1, M, L, D)
    v = F.linear(value, weight[2 * dims:], v_bias).view(outer, length, inner, heads, -1)
    v = v.permute(0, 2, 3, 1, 4).reshape(outer * inner, heads, length, -1)
    out = F.scaled_dot_product_attention(q_k[0], q_k[1], v)
    # (S0 * S1, M, L, D) -> (S0, L, S1, d)
    out = out.view(outer, inner, heads, length, -1).permute(0, 3, 1, 2, 4).reshape(
        outer, length, inner, dims)
    return F.linear(out, attn.out_proj.weight, attn.out_proj.bias)


def random_blocking_mask(num_groups: int, num_points: int, epsilon: float, training: bool,
                         device: torch.device | None = None,
                         generator: torch.Generator | None = None) -> torch.Tensor | None:
    """Attention mask of random blocking for grouped inner-instance attention.

    Args:
        num_groups: G = B * Q, instance sequences.
        num_points: P.
        epsilon: probability of blocking an off-diagonal entry.
        training: blocking happens only when True.
        device: device of the mask.
        generator: optional random generator.

    Returns:
        (G, P, P) bool, True = blocked, never on the diagonal; None when nothing can be blocked
        (eval mode or epsilon 0).
    """
    if not training or epsilon <= 0.0:
        return None
    draw = torch.rand(num_groups, num_points, num_points, device=device, generator=generator)
    eye = torch.eye(num_points, dtype=torch.bool, device=device)
    return (draw < epsilon) & ~eye


class FeatureAggregation(nn.Module):
    """Self-attention within instances (``inner``) or over all queries (``vanilla``).

    Args:
        mode: ``inner`` or ``vanilla``.
        num_points: P.
        embed_dims: d.
        num_heads: attention heads.
        epsilon: random blocking probability for ``inner`` in training.
        dropout: dropout before the residual.
    """

    def __init__(self, mode: str, num_points: int, embed_dims: int, num_heads: int,
                 epsilon: float, dropout: float) -> None:
        super().__init__()
        if mode not in ('inner', 'vanilla'):
            raise ConfigError(f'unknown feature aggregation {mode!r}')
        self.mode = mode
        self.num_points = num_points
        self.num_heads = num_heads
        self.epsilon = epsilon
        self.attn = nn.MultiheadAttention(embed_dims, num_heads, dropout=dropout,
                                          batch_first=True)
        self.dropout = nn.Dropout(dropout)

    def forward(self, content: torch.Tensor, query_pos: torch.Tensor) -> torch.Tensor:
        """Attend and add the residual (the caller applies the norm).

        Args:
            content: (B, Q*P, d).
            query_pos: (B, Q*P, d), added to q and k.

        Returns:
            (B, Q*P, d) ``content + dropout(attention)``.
        """
        batch, total, dims = content.shape
        if self.mode == 'vanilla':
            # (B, Q*P, d) -> (B, Q*P, 1, d): one sequence of all Q*P queries
            out = attend_grouped(self.attn, (content + query_pos)[:, :, None],
                                 content[:, :, None])
            return content + self.dropout(out.reshape(batch, total, dims))
        # (B, Q*P, d) -> (B*Q, P, d)
        grouped = content.reshape(-1, self.num_points, dims)
        qk = grouped + query_pos.reshape(-1, self.num_points, dims)
        mask = random_blocking_mask(grouped.shape[0], self.num_points, self.epsilon,
                                    self.training, content.device)
        if mask is None:
            # (B*Q, P, d) -> (B*Q, P, 1, d): one sequence per instance
            out = attend_grouped(self.attn, qk[:, :, None], grouped[:, :, None])
            return content + self.dropout(out.reshape(batch, total, dims))
        # (G, P, P) -> (G * heads, P, P), the layout nn.MultiheadAttention expects
        mask = mask.repeat_interleave(self.num_heads, dim=0)
        out = self.attn(qk, qk, grouped, attn_mask=mask, need_weights=False)[0]
        return content + self.dropout(out.reshape(batch, total, dims))
