"""Hungarian matching of predictions to GT (docs/spec/model.md section 5, MapTR's assigner).

Cost per (query, GT) = cls_weight * focal cost at the GT class
                     + pts_weight * L1 between the flattened normalised prediction (P * 2 values)
                       and the closest of the GT's equivalent orderings.
The arg-min ordering becomes the regression target. Padded orderings are masked to +inf, so
they can never win (MapTR relies on its -10000 m sentinel being far away; masking is exact).
MapTR's box and IoU costs have weight 0 there and are left out here.

Shape letters: B batch, Q queries (instances), K classes, P points, G GT instances, S orderings.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from scipy.optimize import linear_sum_assignment

from insmapper_ros.errors import ConfigError, InputError
from insmapper_ros.training.targets import Targets

Match = tuple[torch.Tensor, torch.Tensor, torch.Tensor]
"""(pred_idx (M,), gt_idx (M,), perm_idx (M,)) int64, M = min(Q, G), sorted by pred_idx."""


def focal_cost(pred_logits: torch.Tensor, labels: torch.Tensor, alpha: float = 0.25,
               gamma: float = 2.0, eps: float = 1e-12) -> torch.Tensor:
    """Focal matching cost (mmdet ``FocalLossCost``): (N, K) logits, (G,) labels -> (N, G).

    The cost of assigning a query to a GT of class c is its positive focal term at c minus its
    negative focal term at c.
    """
    prob = pred_logits.sigmoid()
    neg = -(1 - prob + eps).log() * (1 - alpha) * prob.pow(gamma)
    pos = -(prob + eps).log() * alpha * (1 - prob).pow(gamma)
    return pos[:, labels] - neg[:, labels]


class HungarianMatcher:
    """One-to-one assignment of queries to GT instances and their best ordering.

    Args:
        cls_weight: weight of the focal classification cost (MapTR 2.0).
        pts_weight: weight of the point L1 cost (MapTR 5.0).
        alpha: focal alpha (0.25).
        gamma: focal gamma (2.0).
    """

    def __init__(self, cls_weight: float = 2.0, pts_weight: float = 5.0, alpha: float = 0.25,
                 gamma: float = 2.0) -> None:
        for name, value in (('cls_weight', cls_weight), ('pts_weight', pts_weight)):
            if not value > 0:
                raise ConfigError(f'matcher {name} = {value!r} must be > 0')
        self.cls_weight = cls_weight
        self.pts_weight = pts_weight
        self.alpha = alpha
        self.gamma = gamma

    @torch.no_grad()
    def cost(self, pred_logits: torch.Tensor, pred_points: torch.Tensor, labels: torch.Tensor,
             points_norm: torch.Tensor,
             valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Cost matrix and best ordering for flat queries against flat GT.

        Args:
            pred_logits: (N, K) logits.
            pred_points: (N, P, 2) normalised points.
            labels: (G,) class ids.
            points_norm: (G, S, P, 2) normalised orderings.
            valid: (G, S) bool.

        Returns:
            cost (N, G) float and perm (N, G) int64, the arg-min valid ordering.
        """
        num_gt, num_perm, num_pts = points_norm.shape[:3]
        if pred_points.shape[1] != num_pts:
            raise InputError(f'predictions have {pred_points.shape[1]} points per instance, '
                             f'targets {num_pts}')
        cls = focal_cost(pred_logits.float(), labels, self.alpha, self.gamma)  # (N, G)
        # (N, P * 2) against (G * S, P * 2): summed absolute differences.
        flat_pred = pred_points.float().flatten(1)
        flat_gt = points_norm.float().reshape(num_gt * num_perm, num_pts * 2)
        l1 = torch.cdist(flat_pred, flat_gt, p=1).view(-1, num_gt, num_perm)  # (N, G, S)
        l1 = l1.masked_fill(~valid[None], float('inf'))
        pts, perm = l1.min(dim=2)
        return self.cls_weight * cls + self.pts_weight * pts, perm

    @torch.no_grad()
    def match(self, pred_logits: torch.Tensor, pred_points: torch.Tensor,
              targets: Sequence[Targets]) -> list[Match]:
        """Match a batch.

        Args:
            pred_logits: (B, Q, K) classification logits.
            pred_points: (B, Q, P, 2) points normalised to [0, 1] over the BEV range.
            targets: B :class:`Targets`.

        Returns:
            B tuples (pred_idx, gt_idx, perm_idx), int64 on the input device.
        """
        batch, num_queries = pred_logits.shape[:2]
        if len(targets) != batch:
            raise InputError(f'{len(targets)} targets for a batch of {batch}')
        device = pred_logits.device
        sizes = [t.num_instances for t in targets]
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        if sum(sizes) == 0:
            return [(empty, empty, empty) for _ in targets]
        # All samples at once (as DETR): (B * Q) queries against all GTs of the batch.
        labels = torch.cat([t.labels for t in targets]).to(device)
        points = torch.cat([t.points_norm for t in targets]).to(device)
        valid = torch.cat([t.valid for t in targets]).to(device)
        # (B, Q, K) -> (B * Q, K); (B, Q, P, 2) -> (B * Q, P, 2)
        cost, perm = self.cost(pred_logits.flatten(0, 1), pred_points.flatten(0, 1), labels,
                               points, valid)
        cost = cost.view(batch, num_queries, -1).cpu()
        perm = perm.view(batch, num_queries, -1).cpu()
        out = []
        for b, (cost_b, perm_b) in enumerate(zip(cost.split(sizes, dim=-1),
                                                 perm.split(sizes, dim=-1), strict=True)):
            if sizes[b] == 0:
                out.append((empty, empty, empty))
                continue
            if not bool(torch.isfinite(cost_b[b]).all()):
                raise InputError(f'non-finite matching cost in batch sample {b} '
                                 '(NaN or inf in pred_logits / pred_points)')
            rows, cols = linear_sum_assignment(cost_b[b].numpy())
            rows_t = torch.as_tensor(rows, dtype=torch.int64)
            cols_t = torch.as_tensor(cols, dtype=torch.int64)
            perm_t = perm_b[b][rows_t, cols_t]
            out.append((rows_t.to(device), cols_t.to(device), perm_t.to(device)))
        return out
