"""Deterministic synthetic MapTR-tiny weights and images, from seeds, with torch alone.

The MapTR-tiny parity fixture (``README.md`` beside this file) stores MapTR's outputs but neither
its 35 M weights nor its 6.5 MB of images: both sides rebuild them from the seeds with these two
functions, MapTR's code in its own environment (``make_tiny_reference.py``) and our test. Only
torch's CPU generator is used (its streams do not depend on numpy's version); the fixture stores
checksums of both so that a generator that ever changed fails with that message, not as a
parity mismatch.

The values are scaled like a trained network's, not like the nano fixture's ``0.02 * N(0, 1)``
noise on MapTR's initialisation: with norm scales near 1 and fan-in scaled kernels, activations
keep their size through ResNet-50's 16 blocks, so the parity test compares numbers that carry
signal rather than values that collapsed towards 0.
"""

from __future__ import annotations

import math

import torch

EMBEDDING_MARKERS = ('embedding', 'embed.', 'level_embeds', 'cams_embeds')


def synthetic_state_dict(entries: list[tuple[str, tuple[int, ...], str]],
                         seed: int) -> dict[str, torch.Tensor]:
    """Values for every ``(key, shape, dtype)`` of a MapTR state dict, drawn in list order.

    Args:
        entries: key, shape and dtype name (``float32``, ``int64``) of each entry, in the order
            of ``state_dict_keys.txt``.
        seed: seed of the one torch generator all values come from.

    Returns:
        key -> tensor: BN running variance 0.5 + U(0, 1), running mean 0.1 N(0, 1), norm scales
        1 + 0.1 N(0, 1), other 1-d tensors (biases) 0.05 N(0, 1), embeddings N(0, 1), kernels
        N(0, 1 / fan_in), integer entries 0.
    """
    generator = torch.Generator().manual_seed(seed)
    out = {}
    for key, shape, dtype in entries:
        if dtype != 'float32':
            out[key] = torch.zeros(shape, dtype=getattr(torch, dtype))
        elif key.endswith('running_var'):
            out[key] = 0.5 + torch.rand(shape, generator=generator)
        elif key.endswith('running_mean'):
            out[key] = 0.1 * torch.randn(shape, generator=generator)
        elif any(marker in key for marker in EMBEDDING_MARKERS):
            out[key] = torch.randn(shape, generator=generator)
        elif len(shape) == 1 and key.endswith('weight'):
            out[key] = 1.0 + 0.1 * torch.randn(shape, generator=generator)
        elif len(shape) == 1:
            out[key] = 0.05 * torch.randn(shape, generator=generator)
        else:
            fan_in = math.prod(shape[1:])
            out[key] = torch.randn(shape, generator=generator) / math.sqrt(fan_in)
    return out


def synthetic_images(seed: int, cams: int, height: int, width: int) -> torch.Tensor:
    """(cams, height, width, 3) uint8 uniform random RGB images from ``seed``."""
    generator = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (cams, height, width, 3), generator=generator, dtype=torch.uint8)


def checksum(tensors: dict[str, torch.Tensor] | list[torch.Tensor]) -> float:
    """Sum of absolute values in float64, over a dict's values or a list."""
    values = tensors.values() if isinstance(tensors, dict) else tensors
    return float(sum(t.double().abs().sum() for t in values))


def read_entries(text: str) -> list[tuple[str, tuple[int, ...], str]]:
    """Parse ``state_dict_keys.txt`` (``key<TAB>shape as a,b,c<TAB>dtype`` per line)."""
    entries = []
    for line in text.splitlines():
        if line.strip():
            key, shape, dtype = line.split('\t')
            entries.append((key, tuple(int(v) for v in shape.split(',') if v), dtype))
    return entries


def format_entries(entries: list[tuple[str, tuple[int, ...], str]]) -> str:
    """The inverse of :func:`read_entries`."""
    return ''.join(f'{key}\t{",".join(str(v) for v in shape)}\t{dtype}\n'
                   for key, shape, dtype in entries)
