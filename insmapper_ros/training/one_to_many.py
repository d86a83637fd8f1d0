"""One-to-many losses (MapTRv2's convergence aid; ``aux.one_to_many_groups`` = k > 0).

In training mode the model also predicts k*Q extra instances (``extras`` keys
:data:`~insmapper_ros.model.outputs.ONE_TO_MANY_LOGITS` and
:data:`~insmapper_ros.model.outputs.ONE_TO_MANY_POINTS`). They are matched, with the same
Hungarian costs, against each sample's ground truth repeated k times, so that every GT instance
gets up to k positives; the losses are :class:`~insmapper_ros.training.losses.SetCriterion`'s on
every decoder layer, multiplied by ``aux.one_to_many_weight`` (lambda, MapTRv2 1.0) and keyed
``o2m.loss_cls``, ``o2m.d0.loss_pts``, ... with their sum under ``o2m.loss``, which the trainer
adds to ``loss``. The positive count is that of the repeated GT (min(k*G, k*Q) per sample), as
MapTRv2 normalises its one-to-many branch.

Shape letters: L decoder layers, B batch, Q one-to-one instances, k groups, K classes,
P points, G GT instances, S orderings.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from insmapper_ros.errors import ConfigError, InputError
from insmapper_ros.model.outputs import (
    ONE_TO_MANY_LOGITS,
    ONE_TO_MANY_POINTS,
    LayerOutput,
    ModelOutput,
)
from insmapper_ros.training.losses import SetCriterion
from insmapper_ros.training.targets import Targets

PREFIX = 'o2m.'


def repeat_targets(targets: Targets, groups: int) -> Targets:
    """The ground truth repeated ``groups`` times (instance ``r * G + g`` is GT ``g``).

    Args:
        targets: G instances, (G,) labels, (G, S, P, 2) orderings, (G, S) valid.
        groups: k >= 1.

    Returns:
        :class:`Targets` with k*G instances.
    """
    if groups < 1:
        raise ConfigError(f'one-to-many groups = {groups!r} must be >= 1')
    return Targets(labels=targets.labels.repeat(groups),
                   points_norm=targets.points_norm.repeat(groups, 1, 1, 1),
                   valid=targets.valid.repeat(groups, 1))


def one_to_many_output(output: ModelOutput) -> ModelOutput | None:
    """The one-to-many predictions as a :class:`ModelOutput`, or None when there are none.

    Args:
        output: model output whose ``extras`` may hold (L, B, k*Q, K) logits and
            (L, B, k*Q, P, 2) normalised points.

    Returns:
        last layer as ``pred_logits`` / ``pred_points``, earlier layers as ``aux_outputs``.

    Raises:
        InputError: when only one of the two entries is there or their shapes disagree.
    """
    logits = output.extras.get(ONE_TO_MANY_LOGITS)
    points = output.extras.get(ONE_TO_MANY_POINTS)
    if logits is None and points is None:
        return None
    if logits is None or points is None or logits.dim() != 4 or points.dim() != 5 \
            or logits.shape[:3] != points.shape[:3]:
        raise InputError(f'one-to-many extras do not fit: logits '
                         f'{None if logits is None else tuple(logits.shape)}, points '
                         f'{None if points is None else tuple(points.shape)}')
    layers = [LayerOutput(pred_logits=lg, pred_points=pt)
              for lg, pt in zip(logits.unbind(0), points.unbind(0), strict=True)]
    return ModelOutput(pred_logits=layers[-1].pred_logits,
                       pred_points=layers[-1].pred_points, aux_outputs=layers[:-1])


class OneToManyCriterion:
    """``o2m.*`` losses of the one-to-many queries against k-times repeated ground truth.

    Args:
        criterion: the one-to-one criterion (its matcher, weights and range are reused).
        groups: k, as in ``aux.one_to_many_groups`` (> 0).
        weight: lambda, as in ``aux.one_to_many_weight`` (> 0).
    """

    def __init__(self, criterion: SetCriterion, groups: int, weight: float) -> None:
        if groups < 1:
            raise ConfigError(f'one-to-many groups = {groups!r} must be >= 1')
        if not weight > 0:
            raise ConfigError(f'one-to-many weight = {weight!r} must be > 0')
        self.criterion = criterion
        self.groups = groups
        self.weight = weight

    def __call__(self, output: ModelOutput,
                 targets: Sequence[Targets]) -> dict[str, torch.Tensor]:
        """Weighted one-to-many losses.

        Args:
            output: model output with the one-to-many ``extras`` (training mode).
            targets: B :class:`Targets` (not repeated).

        Returns:
            ``o2m.<key>`` for every key of :class:`SetCriterion` (each already multiplied by
            lambda), ``o2m.loss`` their sum.

        Raises:
            InputError: when the output has no one-to-many predictions.
        """
        many = one_to_many_output(output)
        if many is None:
            raise InputError('the model output has no one-to-many predictions (eval mode, '
                             'or aux.one_to_many_groups = 0)')
        repeated = [repeat_targets(t, self.groups) for t in targets]
        losses = self.criterion(many, repeated)
        return {PREFIX + key: self.weight * value for key, value in losses.items()}
