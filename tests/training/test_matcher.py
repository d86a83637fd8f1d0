import itertools

import numpy as np
import pytest
import torch

from insmapper_ros.errors import InputError
from insmapper_ros.map_element import MapElement
from insmapper_ros.training import HungarianMatcher, Targets, focal_cost


def _targets(gen, num_gt, num_perm=3, num_pts=5, num_classes=4):
    valid = torch.ones(num_gt, num_perm, dtype=torch.bool)
    if num_gt:
        valid[0, 1:] = False  # padded orderings
    return Targets(labels=torch.randint(0, num_classes, (num_gt,), generator=gen),
                   points_norm=torch.rand(num_gt, num_perm, num_pts, 2, generator=gen),
                   valid=valid)


def _brute_force(cost):
    """Minimum total cost over all injective assignments (small matrices only)."""
    q, g = cost.shape
    if g <= q:
        return min(sum(cost[r, c] for c, r in enumerate(rows))
                   for rows in itertools.permutations(range(q), g))
    return min(sum(cost[r, c] for r, c in enumerate(cols))
               for cols in itertools.permutations(range(g), q))


def test_batched_equals_per_sample_and_is_optimal():
    gen = torch.Generator().manual_seed(0)
    logits = torch.randn(3, 5, 4, generator=gen)
    points = torch.rand(3, 5, 5, 2, generator=gen)
    targets = [_targets(gen, 2), _targets(gen, 0), _targets(gen, 4)]
    matcher = HungarianMatcher()
    batched = matcher.match(logits, points, targets)
    for b, target in enumerate(targets):
        single = matcher.match(logits[b:b + 1], points[b:b + 1], [target])[0]
        for got, want in zip(batched[b], single, strict=True):
            torch.testing.assert_close(got, want)
        if target.num_instances:
            cost, perm = matcher.cost(logits[b], points[b], target.labels, target.points_norm,
                                      target.valid)
            rows, cols, perms = batched[b]
            assert len(rows) == min(5, target.num_instances)
            assert float(cost[rows, cols].sum()) == pytest.approx(_brute_force(cost.numpy()),
                                                                  rel=1e-6)
            torch.testing.assert_close(perms, perm[rows, cols])


def test_empty_targets_work():
    gen = torch.Generator().manual_seed(1)
    logits, points = torch.randn(2, 4, 4), torch.rand(2, 4, 5, 2)
    out = HungarianMatcher().match(logits, points, [_targets(gen, 0), _targets(gen, 0)])
    assert all(len(t) == 0 and t.dtype == torch.int64 for m in out for t in m)


def test_chosen_permutation_is_the_closest_and_padding_never_wins():
    pred = torch.rand(1, 1, 5, 2, generator=torch.Generator().manual_seed(2))
    orderings = torch.stack([pred[0, 0].flip(0), pred[0, 0] + 0.01, pred[0, 0] + 0.2,
                             pred[0, 0]])  # the exact copy is padding
    valid = torch.tensor([[True, True, True, False]])
    target = Targets(torch.tensor([1]), orderings[None], valid)
    _, _, perm = HungarianMatcher().match(torch.zeros(1, 1, 4), pred, [target])[0]
    assert perm.tolist() == [1]


def test_focal_cost_formula():
    logits = torch.tensor([[0.3, -1.2]])
    p = torch.sigmoid(logits[0, 1])
    want = -torch.log(p) * 0.25 * (1 - p) ** 2 + torch.log(1 - p) * 0.75 * p ** 2
    torch.testing.assert_close(focal_cost(logits, torch.tensor([1]))[0, 0], want)
    # A confident correct class costs less than a confident wrong one.
    sure = torch.tensor([[6.0, -6.0]])
    assert focal_cost(sure, torch.tensor([0]))[0, 0] < focal_cost(sure, torch.tensor([1]))[0, 0]


def test_point_count_mismatch_is_an_input_error():
    target = _targets(torch.Generator().manual_seed(3), 1, num_pts=5)
    with pytest.raises(InputError, match='7 points'):
        HungarianMatcher().match(torch.zeros(1, 2, 4), torch.rand(1, 2, 7, 2), [target])


def test_targets_from_elements_normalise_permutations():
    line = MapElement(0, np.array([[-30.0, -15.0], [30.0, 15.0]]))
    ring = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0], [0.0, 0.0]])
    crossing = MapElement(1, ring, closed=True)
    targets = Targets.from_elements([line, crossing], n_points=20, max_shifts=19)
    assert targets.points_norm.shape == (2, 19, 20, 2)
    assert targets.labels.tolist() == [0, 1]
    assert targets.valid.sum(dim=1).tolist() == [2, 4]  # 2 orderings; 4 cyclic shifts
    torch.testing.assert_close(targets.points_norm[0, 0, 0], torch.tensor([0.0, 0.0]))
    torch.testing.assert_close(targets.points_norm[0, 1, 0], torch.tensor([1.0, 1.0]))
    real = targets.points_norm[targets.valid]
    assert float(real.min()) >= 0.0 and float(real.max()) <= 1.0
    assert Targets.from_elements([]).num_instances == 0


def test_targets_reject_an_instance_without_valid_ordering():
    with pytest.raises(InputError, match=r'\[0\]'):
        Targets(torch.tensor([0]), torch.zeros(1, 2, 3, 2), torch.zeros(1, 2, dtype=torch.bool))


def test_non_finite_predictions_are_an_input_error():
    target = _targets(torch.Generator().manual_seed(4), 2)
    points = torch.rand(1, 3, 5, 2)
    points[0, 1, 2, 0] = float('nan')
    with pytest.raises(InputError, match='sample 0'):
        HungarianMatcher().match(torch.zeros(1, 3, 4), points, [target])
