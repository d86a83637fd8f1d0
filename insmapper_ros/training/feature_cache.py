"""Frozen-backbone training: each frame's backbone output computed once and reused.

With ``train.feature_cache = k > 0`` the trainer freezes the whole backbone (no gradients, eval
mode, so its BatchNorm uses the pretrained statistics) and trains the neck, view transform and
decoder on backbone outputs it keeps in memory: the backbone runs once per frame and variant,
not on every step, and its backward pass is gone. A frame has ``k`` photometric variants (a
fixed distortion seed each; with ``train.photometric`` off every variant is the same raw frame,
so ``k = 1`` is the only sensible value then); a sample draws one of them.

What it buys is measured by ``benchmarks/eight_frame.py --set feature_cache=4`` against the
fine-tuned backbone (docs/training.md, "Frozen-feature cache").

Shape letters: B batch, N cameras, C backbone channels, h/w feature rows/columns.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class BackboneFeatureCache:
    """Backbone outputs by ``(frame index, variant)``, computed on first use.

    Args:
        backbone: the frozen backbone (run in eval mode without autograd).
        max_bytes: memory bound of the stored outputs; once reached, further outputs are
            computed on every use and not stored (counted in :attr:`uncached`).

    Attributes:
        hits / misses: lookups that found / computed their output.
        uncached: misses whose output did not fit under ``max_bytes``.
        bytes: memory held by the stored outputs.
    """

    def __init__(self, backbone: nn.Module, max_bytes: int) -> None:
        self.backbone = backbone
        self.max_bytes = max_bytes
        self._store: dict[tuple[int, int], torch.Tensor] = {}
        self.hits = self.misses = self.uncached = self.bytes = 0

    def __len__(self) -> int:
        return len(self._store)

    def features(self, keys: Sequence[tuple[int, int]], images: torch.Tensor) -> torch.Tensor:
        """(B, N, C, h, w) backbone outputs of ``images`` (B, N, 3, H, W), one key per sample.

        Runs under the caller's autocast: outputs are stored in the dtype the backbone
        produced there (bf16 under bf16 autocast), so a hit returns exactly what a fresh run
        would.
        """
        if len(keys) != images.shape[0]:
            raise ValueError(f'{len(keys)} keys for a batch of {images.shape[0]}')
        missing = [i for i, key in enumerate(keys) if key not in self._store]
        computed = {}
        if missing:
            computed = dict(zip(missing, self._run(images[missing]), strict=True))
        out = []
        for i, key in enumerate(keys):
            if i in computed:
                self.misses += 1
                value = computed[i].clone()  # its own storage, not a view of the batch
                size = value.numel() * value.element_size()
                if self.bytes + size <= self.max_bytes:
                    self._store[key] = value
                    self.bytes += size
                else:
                    self.uncached += 1
            else:
                self.hits += 1
                value = self._store[key]
            out.append(value)
        return torch.stack(out)

    def _run(self, images: torch.Tensor) -> torch.Tensor:
        """(b, N, 3, H, W) -> (b, N, C, h, w), backbone in eval mode, no autograd."""
        was_training = self.backbone.training
        self.backbone.eval()
        try:
            with torch.no_grad():
                flat = self.backbone(images.flatten(0, 1))
        finally:
            self.backbone.train(was_training)
        return flat.view(*images.shape[:2], *flat.shape[1:])


def freeze_backbone(backbone: nn.Module) -> int:
    """Take every backbone parameter out of training; returns how many tensors were frozen."""
    params = list(backbone.parameters())
    for param in params:
        param.requires_grad_(False)
    return len(params)
