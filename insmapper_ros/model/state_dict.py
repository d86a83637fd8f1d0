"""The one strict comparison of a state dict against a module's own, shared by every loader."""

from __future__ import annotations

import torch

from insmapper_ros.errors import CheckpointError


def check_state_dict(own: dict[str, torch.Tensor], state: dict[str, torch.Tensor],
                     source: str) -> None:
    """Raise :class:`CheckpointError` unless ``state`` has exactly ``own``'s keys and shapes.

    Args:
        own: the receiving module's ``state_dict()``.
        state: tensors to load.
        source: what is being loaded, for the message (a path, ``'ResNet weights'``, ...).
    """
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise CheckpointError(f'{source}: state dict does not match the model: '
                              f'missing keys {missing}, unexpected keys {unexpected}')
    for key, value in state.items():
        if value.shape != own[key].shape:
            raise CheckpointError(f'{source}: {key!r} has shape {tuple(value.shape)}, the model '
                                  f'expects {tuple(own[key].shape)}')
