"""Device and precision names of inference and training: their one home, torch-free.

The node's parameters (``model.device``, ``model.precision``), the inference
:class:`~insmapper_ros.model.mapper.MapPredictor`, the demo and the trainer's config and command
line all accept these names; a test checks that the dtype table of
:mod:`insmapper_ros.model.mapper` covers :data:`PRECISIONS`.
"""

from __future__ import annotations

# 'auto': CUDA when available, else the CPU. 'cuda:<index>' is also accepted where noted.
DEVICES: tuple[str, ...] = ('auto', 'cpu', 'cuda')

# Inference precisions (autocast dtypes); fp16 needs CUDA.
PRECISIONS: tuple[str, ...] = ('fp32', 'fp16', 'bf16')

# Training precisions: 'auto' picks the recipe's default for the device, then one of the above.
TRAIN_PRECISIONS: tuple[str, ...] = ('auto', 'fp32', 'bf16', 'fp16')
