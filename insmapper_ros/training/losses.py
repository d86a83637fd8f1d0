"""Set-prediction losses with deep supervision (docs/spec/model.md section 5; MapTR's head losses).

Per decoder layer, after its own Hungarian matching:

- ``loss_cls``: sigmoid focal loss (gamma 2, alpha 0.25) over all Q x K logits, unmatched
  queries with an all-zero target (mmdet ``FocalLoss``), summed and divided by the number of
  positives;
- ``loss_pts``: L1 between matched normalised points and the matched GT ordering, summed over
  points and coordinates, divided by the number of positives (MapTR ``PtsL1Loss``);
- ``loss_dir``: for the P - 1 consecutive-point direction vectors, 1 - cos between prediction
  (de-normalised to metres) and target (metres), summed, divided by the number of positives
  (MapTR ``PtsDirCosLoss``, ``dir_interval`` 1).

The number of positives is the batch's matched count, at least 1. Keys: ``loss_cls``,
``loss_pts``, ``loss_dir`` for the last layer, ``d{i}.loss_*`` for earlier layer i (0 = first),
and ``loss`` the weighted total. Values in the dictionary are already weighted.

Deviation from MapTR: no distributed ``reduce_mean`` of the positive count (single process);
MapTR's box and IoU losses (weight 0 there) are not implemented.

Shape letters: B batch, Q queries, K classes, P points, G GT instances, S orderings.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812 (the usual alias)

from insmapper_ros.errors import ConfigError, InputError
from insmapper_ros.geometry import DEFAULT_RANGE, BevRange
from insmapper_ros.model.outputs import LayerOutput, ModelOutput
from insmapper_ros.training.matcher import HungarianMatcher, Match
from insmapper_ros.training.targets import Targets


@dataclass(frozen=True)
class LossWeights:
    """The one weight table (MapTR-tiny values); every term has a positive weight.

    Attributes:
        cls: focal classification weight.
        pts: point L1 weight.
        dir: direction cosine weight.
    """

    cls: float = 2.0
    pts: float = 5.0
    dir: float = 0.005

    def __post_init__(self) -> None:
        """Reject zero or negative weights (no zero-weight terms, docs/style.md convention 7)."""
        for name in ('cls', 'pts', 'dir'):
            value = getattr(self, name)
            if not value > 0:
                raise ConfigError(f'loss weight {name} = {value!r} must be > 0; drop the term '
                                  'in code instead of weighting it 0')


def sigmoid_focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.25,
                       gamma: float = 2.0) -> torch.Tensor:
    """Element-wise sigmoid focal loss (mmdet ``py_sigmoid_focal_loss``), same shape as input."""
    prob = logits.sigmoid()
    pt = (1 - prob) * target + prob * (1 - target)
    weight = (alpha * target + (1 - alpha) * (1 - target)) * pt.pow(gamma)
    return F.binary_cross_entropy_with_logits(logits, target, reduction='none') * weight


class SetCriterion:
    """Matching plus the three losses on every decoder layer.

    Args:
        weights: the loss weight table.
        matcher: the Hungarian matcher (its own cost weights).
        bev_range: range used to de-normalise points to metres for the direction loss.
        focal_alpha: focal alpha of the classification loss.
        focal_gamma: focal gamma of the classification loss.
    """

    def __init__(self, weights: LossWeights = LossWeights(),
                 matcher: HungarianMatcher | None = None,
                 bev_range: BevRange = DEFAULT_RANGE, focal_alpha: float = 0.25,
                 focal_gamma: float = 2.0) -> None:
        self.weights = weights
        self.matcher = matcher if matcher is not None else HungarianMatcher()
        self.bev_range = bev_range
        self.focal_alpha = focal_alpha
        self.focal_gamma = focal_gamma

    def __call__(self, outputs: ModelOutput,
                 targets: Sequence[Targets]) -> dict[str, torch.Tensor]:
        """Losses of all layers and their total.

        Args:
            outputs: model output; ``pred_logits`` (B, Q, K), ``pred_points`` (B, Q, P, 2)
                normalised, plus ``aux_outputs`` for the earlier layers.
            targets: B :class:`Targets`, on any device.

        Returns:
            Weighted scalar losses by key and their sum under ``loss``.
        """
        device = outputs.pred_logits.device
        targets = [t.to(device) for t in targets]
        num_pos = max(sum(min(t.num_instances, outputs.pred_logits.shape[1])
                          for t in targets), 1)
        losses: dict[str, torch.Tensor] = {}
        layers = [*outputs.aux_outputs, outputs]
        for i, layer in enumerate(layers):
            prefix = '' if i == len(layers) - 1 else f'd{i}.'
            for name, value in self.layer_losses(layer, targets, num_pos).items():
                losses[prefix + name] = value
        losses['loss'] = torch.stack(list(losses.values())).sum()
        return losses

    def layer_losses(self, layer: LayerOutput, targets: Sequence[Targets],
                     num_pos: int) -> dict[str, torch.Tensor]:
        """Weighted ``loss_cls``, ``loss_pts``, ``loss_dir`` of one layer (own matching)."""
        logits, points = layer.pred_logits, layer.pred_points
        if points.dim() != 4 or points.shape[-1] != 2 or points.shape[:2] != logits.shape[:2]:
            raise InputError(f'pred_points {tuple(points.shape)} does not fit pred_logits '
                             f'{tuple(logits.shape)}')
        matches = self.matcher.match(logits, points, targets)
        batch_idx, pred_idx, tgt_labels, tgt_points = self._gather(matches, targets, points)
        cls_target = torch.zeros_like(logits)
        cls_target[batch_idx, pred_idx, tgt_labels] = 1.0
        loss_cls = sigmoid_focal_loss(logits, cls_target, self.focal_alpha,
                                      self.focal_gamma).sum() / num_pos
        matched = points[batch_idx, pred_idx]  # (M, P, 2) normalised
        loss_pts = (matched - tgt_points).abs().sum() / num_pos
        loss_dir = self._direction_loss(matched, tgt_points) / num_pos
        return {
            'loss_cls': self.weights.cls * loss_cls,
            'loss_pts': self.weights.pts * loss_pts,
            'loss_dir': self.weights.dir * loss_dir,
        }

    @staticmethod
    def _gather(matches: list[Match], targets: Sequence[Targets], points: torch.Tensor):
        """Flatten matches to (M,) batch, query, label indices and (M, P, 2) target points."""
        batch_idx = torch.cat([torch.full_like(m[0], b) for b, m in enumerate(matches)])
        pred_idx = torch.cat([m[0] for m in matches])
        labels = torch.cat([t.labels[m[1]] for t, m in zip(targets, matches, strict=True)])
        tgt_points = torch.cat([t.points_norm[m[1], m[2]]
                                for t, m in zip(targets, matches, strict=True)])
        return batch_idx, pred_idx, labels, tgt_points.to(points.dtype)

    def _to_m(self, points_norm: torch.Tensor) -> torch.Tensor:
        """(..., 2) normalised -> metres (same mapping as ``geometry.points_norm_to_m``)."""
        r = self.bev_range
        lo = points_norm.new_tensor([r.x_min, r.y_min])
        size = points_norm.new_tensor([r.x_max - r.x_min, r.y_max - r.y_min])
        return points_norm * size + lo

    def _direction_loss(self, pred_norm: torch.Tensor, tgt_norm: torch.Tensor) -> torch.Tensor:
        """Sum over matched instances of sum_j (1 - cos) of consecutive-point directions."""
        if pred_norm.shape[0] == 0:
            return pred_norm.sum() * 0.0
        pred_m, tgt_m = self._to_m(pred_norm), self._to_m(tgt_norm)
        pred_dir = (pred_m[:, 1:] - pred_m[:, :-1]).flatten(0, 1)  # (M * (P - 1), 2)
        tgt_dir = (tgt_m[:, 1:] - tgt_m[:, :-1]).flatten(0, 1)
        ones = pred_dir.new_ones(pred_dir.shape[0])
        return F.cosine_embedding_loss(pred_dir, tgt_dir, ones, reduction='sum')
