"""Inner-instance feature aggregation (paper section 4.4, Fig. 8; docs/spec/model.md 3.3).

A self-attention over all Q*P decoder queries whose mask is block-diagonal: a query attends only
to the P queries of its own instance. Because the mask is block-diagonal it is computed as an
attention over each instance's P queries (reshape (B, Q*P, d) -> (B*Q, P, d)), which is the same
attention at a fraction of the cost. Random blocking (training only) removes each off-diagonal
same-instance entry with probability epsilon; the diagonal is never blocked, so no row is empty.
One mask is drawn per instance and sample, shared by the heads **[our choice]**.

Modes: ``inner`` (the paper's module, epsilon 0 allowed) and ``vanilla`` (the same attention
unmasked over all Q*P queries, the paper's ablation). ``off`` builds no module.
"""

from __future__ import annotations

import torch
from torch import nn

from insmapper_ros.errors import ConfigError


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
            qk = content + query_pos
            return content + self.dropout(self.attn(qk, qk, content, need_weights=False)[0])
        # (B, Q*P, d) -> (B*Q, P, d)
        grouped = content.reshape(-1, self.num_points, dims)
        qk = grouped + query_pos.reshape(-1, self.num_points, dims)
        mask = random_blocking_mask(grouped.shape[0], self.num_points, self.epsilon,
                                    self.training, content.device)
        if mask is not None:
            # (G, P, P) -> (G * heads, P, P), the layout nn.MultiheadAttention expects
            mask = mask.repeat_interleave(self.num_heads, dim=0)
        out = self.attn(qk, qk, grouped, attn_mask=mask, need_weights=False)[0]
        return content + self.dropout(out.reshape(batch, total, dims))
