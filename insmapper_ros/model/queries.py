"""Query generation (paper section 4.2, Eq. 2) and inner-instance query fusion (section 4.3).

Queries are ordered instance-major: query ``j = q * P + p`` is point ``p`` of instance ``q``.
Each query is 2d wide: the first d channels are the positional part, the last d the content.

Schemes (docs/spec/model.md 3.1):
    ``basic``: Q*P independent embeddings (DETR).
    ``hierarchical``: instance (Q, 2d) + point (P, 2d) shared by all instances (MapTR).
    ``hybrid``: instance (Q, 2d) + point (Q*P, 2d), one distinct point query per point of every
        instance (InsMapper).

Fusion (docs/spec/model.md 3.2), applied once before the decoder to the content part only; the
positional part is returned unchanged **[our choice]**:
    ``none``: identity.
    ``mean``: add the instance mean of the content to each of its points.
    ``ffn``: MLP over the concatenated P contents of an instance, residual, LayerNorm.
    ``attention``: self-attention over the P queries of each instance (positional part added to
        q and k), residual, LayerNorm **[our choice]** (the paper's f).

One-to-many queries (MapTRv2's convergence aid, ``aux.one_to_many_groups`` = k > 0, training
only): k * Q extra instances in the same instance-major layout, extra instance ``g * Q + i``
with its own learned instance embedding plus the point queries of one-to-one instance ``i``
(``hierarchical``: the shared P point queries, as MapTRv2; ``hybrid``: instance ``i``'s own P
point queries) **[our choice]**; ``basic`` has no instance embedding and gets k * Q * P
independent embeddings of its own.
"""

from __future__ import annotations

import torch
from torch import nn

from insmapper_ros.errors import ConfigError


class QueryGenerator(nn.Module):
    """Learned query embeddings.

    Args:
        scheme: ``basic``, ``hierarchical`` or ``hybrid``.
        num_instances: Q.
        num_points: P.
        embed_dims: d (each query is 2d wide).
    """

    def __init__(self, scheme: str, num_instances: int, num_points: int,
                 embed_dims: int) -> None:
        super().__init__()
        self.scheme = scheme
        self.num_instances = num_instances
        self.num_points = num_points
        total = num_instances * num_points
        if scheme == 'basic':
            self.point_embed = nn.Embedding(total, 2 * embed_dims)
        elif scheme == 'hierarchical':
            self.instance_embed = nn.Embedding(num_instances, 2 * embed_dims)
            self.point_embed = nn.Embedding(num_points, 2 * embed_dims)
        elif scheme == 'hybrid':
            self.instance_embed = nn.Embedding(num_instances, 2 * embed_dims)
            self.point_embed = nn.Embedding(total, 2 * embed_dims)
        else:
            raise ConfigError(f'unknown query scheme {scheme!r}')

    def forward(self) -> torch.Tensor:
        """(Q*P, 2d) queries, instance-major."""
        if self.scheme == 'basic':
            return self.point_embed.weight
        instance = self.instance_embed.weight  # (Q, 2d)
        point = self.point_embed.weight.view(-1 if self.scheme == 'hybrid' else 1,
                                             self.num_points, instance.shape[-1])
        # (Q, 1, 2d) + (Q or 1, P, 2d) -> (Q*P, 2d)
        return (instance[:, None, :] + point).flatten(0, 1)


class QueryFusion(nn.Module):
    """Inner-instance query fusion; mixes queries only within an instance.

    Args:
        mode: ``none``, ``mean``, ``ffn`` or ``attention``.
        num_points: P.
        embed_dims: d.
        num_heads: heads of the ``attention`` mode.
        ffn_hidden: hidden width of the ``ffn`` mode.
        dropout: dropout on the update before the residual.
    """

    def __init__(self, mode: str, num_points: int, embed_dims: int, num_heads: int,
                 ffn_hidden: int, dropout: float) -> None:
        super().__init__()
        self.mode = mode
        self.num_points = num_points
        if mode == 'attention':
            self.attn = nn.MultiheadAttention(embed_dims, num_heads, dropout=dropout,
                                              batch_first=True)
        elif mode == 'ffn':
            self.mlp = nn.Sequential(nn.Linear(num_points * embed_dims, ffn_hidden),
                                     nn.ReLU(inplace=True),
                                     nn.Linear(ffn_hidden, num_points * embed_dims))
        elif mode not in ('none', 'mean'):
            raise ConfigError(f'unknown query fusion {mode!r}')
        if mode in ('attention', 'ffn'):
            self.dropout = nn.Dropout(dropout)
            self.norm = nn.LayerNorm(embed_dims)

    def forward(self, query_pos: torch.Tensor, content: torch.Tensor) -> torch.Tensor:
        """Fuse the content of each instance's queries.

        Args:
            query_pos: (B, Q*P, d) positional part.
            content: (B, Q*P, d) content part.

        Returns:
            (B, Q*P, d) fused content.
        """
        if self.mode == 'none':
            return content
        batch, total, dims = content.shape
        # (B, Q*P, d) -> (B*Q, P, d)
        grouped = content.reshape(-1, self.num_points, dims)
        if self.mode == 'mean':
            return (grouped + grouped.mean(1, keepdim=True)).view(batch, total, dims)
        if self.mode == 'ffn':
            update = self.mlp(grouped.flatten(1)).view_as(grouped)
        else:
            qk = grouped + query_pos.reshape(-1, self.num_points, dims)
            update = self.attn(qk, qk, grouped, need_weights=False)[0]
        return self.norm(grouped + self.dropout(update)).view(batch, total, dims)


def _side_generator() -> torch.Generator:
    """A generator seeded from a copy of the global one; the global stream does not move.

    The one-to-many embeddings draw from it, so that every other weight initialises exactly
    as with k = 0 under the same ``torch.manual_seed``.
    """
    copy = torch.Generator()
    copy.set_state(torch.get_rng_state())
    seed = int(torch.randint(0, 1 << 62, (1,), generator=copy))
    return torch.Generator().manual_seed(seed)


def _embedding(rows: int, dims: int, generator: torch.Generator) -> nn.Embedding:
    """An ``nn.Embedding`` with N(0, 1) weights (its default) drawn from ``generator``."""
    embed = nn.Embedding(rows, dims, _weight=torch.empty(rows, dims))
    nn.init.normal_(embed.weight, generator=generator)
    return embed


class OneToManyQueries(nn.Module):
    """The k * Q extra instance queries of one-to-many training (see the module docstring).

    Args:
        scheme: the :class:`QueryGenerator` scheme they extend.
        groups: k > 0.
        num_instances: Q of the one-to-one set.
        num_points: P.
        embed_dims: d (each query is 2d wide).
    """

    def __init__(self, scheme: str, groups: int, num_instances: int, num_points: int,
                 embed_dims: int) -> None:
        super().__init__()
        if groups <= 0:
            raise ConfigError(f'one-to-many groups = {groups!r} must be > 0')
        if scheme not in ('basic', 'hierarchical', 'hybrid'):
            raise ConfigError(f'unknown query scheme {scheme!r}')
        self.scheme = scheme
        self.groups = groups
        self.num_instances = num_instances
        self.num_points = num_points
        generator = _side_generator()
        if scheme == 'basic':
            self.point_embed = _embedding(groups * num_instances * num_points, 2 * embed_dims,
                                          generator)
        else:
            self.instance_embed = _embedding(groups * num_instances, 2 * embed_dims, generator)

    @property
    def num_extra_instances(self) -> int:
        """The number of extra instances, k * Q."""
        return self.groups * self.num_instances

    def forward(self, queries: QueryGenerator) -> torch.Tensor:
        """(k*Q*P, 2d) extra queries, instance-major, sharing ``queries``' point embeddings."""
        if self.scheme == 'basic':
            return self.point_embed.weight
        dims = self.instance_embed.weight.shape[-1]
        # (k, Q, 1, 2d) + (1, Q or 1, P, 2d) -> (k*Q*P, 2d)
        instance = self.instance_embed.weight.view(self.groups, self.num_instances, 1, dims)
        point = queries.point_embed.weight.view(1, -1 if self.scheme == 'hybrid' else 1,
                                                self.num_points, dims)
        return (instance + point).flatten(0, 2)
