"""Training: targets, Hungarian matching and the set-prediction losses. ROS-free."""

from insmapper_ros.training.losses import LossWeights, SetCriterion, sigmoid_focal_loss
from insmapper_ros.training.matcher import HungarianMatcher, Match, focal_cost
from insmapper_ros.training.targets import Targets

__all__ = [
    'HungarianMatcher', 'LossWeights', 'Match', 'SetCriterion', 'Targets', 'focal_cost',
    'sigmoid_focal_loss',
]
