"""Frozen stages and ``norm_eval`` for the image backbones (ResNet, EfficientNet-Lite0).

A backbone lists the modules its ``frozen_stages`` freeze (:meth:`FreezableBackbone.
_frozen_modules`); this base class takes their gradients away once and keeps them, and with
``norm_eval`` every BatchNorm, in eval mode whenever the network trains.
"""

from __future__ import annotations

from torch import nn


class FreezableBackbone(nn.Module):
    """Base of the backbones.

    Subclasses set ``frozen_stages`` and ``norm_eval``, define :meth:`_frozen_modules` and call
    :meth:`_freeze` at the end of ``__init__``.
    """

    frozen_stages: int
    norm_eval: bool

    def _frozen_modules(self) -> list[nn.Module]:
        raise NotImplementedError

    def _freeze(self) -> None:
        for module in self._frozen_modules():
            for param in module.parameters():
                param.requires_grad_(False)

    def train(self, mode: bool = True) -> FreezableBackbone:
        """Set train/eval mode, keeping frozen stages and (``norm_eval``) BatchNorm in eval."""
        super().train(mode)
        if mode:
            for module in self._frozen_modules():
                module.eval()
            if self.norm_eval:
                for module in self.modules():
                    if isinstance(module, nn.BatchNorm2d):
                        module.eval()
        return self
