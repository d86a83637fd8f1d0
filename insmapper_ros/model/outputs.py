"""Named model outputs (docs/style.md convention 7).

Shape letters: B batch, Q instances (N_I), P points per instance (n_p), K classes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch

ONE_TO_MANY_LOGITS = 'one_to_many_logits'
"""``extras`` key: (L, B, k*Q, K) logits of the one-to-many queries, every decoder layer (first
layer first); present in training mode with ``aux.one_to_many_groups`` = k > 0 only."""
ONE_TO_MANY_POINTS = 'one_to_many_points'
"""``extras`` key: (L, B, k*Q, P, 2) normalised points of the one-to-many queries (as above)."""
PV_SEG = 'pv_seg'
"""``extras`` key: (B, N, 1, h, w) perspective-view line segmentation logits on the neck's
feature grid; present in training mode with ``aux.pv_seg_weight`` > 0 only."""
DEPTH = 'depth'
"""``extras`` key: (B, N, D, h, w) depth-bin logits on the neck's feature grid; present in
training mode with ``aux.depth_weight`` > 0 only."""


@dataclass
class LayerOutput:
    """Predictions of one decoder layer.

    Attributes:
        pred_logits: (B, Q, K) float classification logits (sigmoid, not softmax).
        pred_points: (B, Q, P, 2) float points normalised to [0, 1] over the BEV range,
            (x_norm, y_norm) in ``base_link``
            (see :func:`insmapper_ros.geometry.points_m_to_norm`).
    """

    pred_logits: torch.Tensor
    pred_points: torch.Tensor


@dataclass
class ModelOutput(LayerOutput):
    """Last-layer predictions plus the earlier layers for deep supervision.

    Attributes:
        aux_outputs: one :class:`LayerOutput` per earlier decoder layer, first layer first
            (empty with a single-layer decoder).
        extras: optional named auxiliary tensors (for example a BEV segmentation map) that
            optional training aids add; empty for the paper configuration. Keys:
            ``bev_seg``, :data:`ONE_TO_MANY_LOGITS` / :data:`ONE_TO_MANY_POINTS` and
            :data:`PV_SEG`.
    """

    aux_outputs: list[LayerOutput] = field(default_factory=list)
    extras: dict[str, torch.Tensor] = field(default_factory=dict)

    def map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> ModelOutput:
        """A copy with ``fn`` applied to every tensor (e.g. ``lambda t: t.float()``)."""
        return ModelOutput(fn(self.pred_logits), fn(self.pred_points),
                           [LayerOutput(fn(a.pred_logits), fn(a.pred_points))
                            for a in self.aux_outputs],
                           {k: fn(v) for k, v in self.extras.items()})
