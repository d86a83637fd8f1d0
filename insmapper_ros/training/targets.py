"""Training targets of one sample: labels and permutation-equivalent point sets.

Shape letters: G GT instances, S permutations per instance (MapTR: n_points - 1 = 19), P points.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from insmapper_ros.errors import InputError
from insmapper_ros.geometry import DEFAULT_RANGE, BevRange, points_m_to_norm
from insmapper_ros.map_element import MapElement


@dataclass(frozen=True, eq=False)
class Targets:
    """Ground truth of one sample, ready for matching and the losses.

    Attributes:
        labels: (G,) int64 class ids.
        points_norm: (G, S, P, 2) float32, each instance's S equivalent orderings (x_norm,
            y_norm) normalised over the BEV range (docs/spec/model.md section 1). Rows where
            ``valid`` is False are padding and hold the normalised sentinel; they never win a
            match.
        valid: (G, S) bool, True for real orderings; every instance has at least one.
    """

    labels: torch.Tensor
    points_norm: torch.Tensor
    valid: torch.Tensor

    def __post_init__(self) -> None:
        """Check the shapes agree."""
        g = self.labels.shape[0]
        if (self.labels.dim() != 1 or self.points_norm.dim() != 4
                or self.points_norm.shape[0] != g or self.points_norm.shape[-1] != 2
                or tuple(self.valid.shape) != tuple(self.points_norm.shape[:2])):
            raise InputError(
                f'inconsistent target shapes: labels {tuple(self.labels.shape)}, points_norm '
                f'{tuple(self.points_norm.shape)}, valid {tuple(self.valid.shape)}')
        if g and not bool(self.valid.any(dim=1).all()):
            bad = torch.nonzero(~self.valid.any(dim=1)).flatten().tolist()
            raise InputError(f'GT instances {bad} have no valid ordering')

    @property
    def num_instances(self) -> int:
        """G."""
        return int(self.labels.shape[0])

    def to(self, device: torch.device | str) -> Targets:
        """A copy on ``device``."""
        return Targets(self.labels.to(device), self.points_norm.to(device), self.valid.to(device))

    @staticmethod
    def from_permutations(labels: Sequence[int] | np.ndarray, points_m: np.ndarray,
                          valid: np.ndarray, bev_range: BevRange = DEFAULT_RANGE) -> Targets:
        """Build from metric permutation targets.

        Args:
            labels: G class ids.
            points_m: (G, S, P, 2) float metres in ``base_link`` (the output of
                :func:`insmapper_ros.data.ground_truth.permutation_targets`).
            valid: (G, S) bool.
            bev_range: the range used for normalisation.
        """
        points_m = np.asarray(points_m, dtype=np.float64)
        return Targets(
            labels=torch.as_tensor(np.asarray(labels, dtype=np.int64).reshape(-1)),
            points_norm=torch.as_tensor(points_m_to_norm(points_m, bev_range),
                                        dtype=torch.float32),
            valid=torch.as_tensor(np.asarray(valid, dtype=bool)),
        )

    @staticmethod
    def from_elements(elements: Sequence[MapElement], n_points: int = 20, max_shifts: int = 19,
                      rng: np.random.Generator | None = None,
                      bev_range: BevRange = DEFAULT_RANGE) -> Targets:
        """Build from GT map elements (``base_link`` metres) with MapTR's permutations.

        Args:
            elements: G ground-truth elements.
            n_points: P, points per ordering (paper 20).
            max_shifts: S, orderings per instance (MapTR 19).
            rng: random generator for polygon shift subsets (see ``permutation_targets``).
            bev_range: the range for clamping and normalisation.
        """
        # Imported here: ground truth is a sibling subsystem; training only needs this one call.
        from insmapper_ros.data.ground_truth import permutation_targets

        elements = list(elements)
        if not elements:
            return Targets(
                labels=torch.zeros(0, dtype=torch.int64),
                points_norm=torch.zeros(0, max_shifts, n_points, 2),
                valid=torch.zeros(0, max_shifts, dtype=torch.bool))
        points_m, valid = permutation_targets(elements, n_points=n_points,
                                              max_shifts=max_shifts, rng=rng,
                                              bev_range=bev_range)
        return Targets.from_permutations([int(e.category) for e in elements], points_m, valid,
                                         bev_range)
