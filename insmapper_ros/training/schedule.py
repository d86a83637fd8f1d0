"""AdamW parameter groups and the warm-up + cosine learning-rate schedule (MapTR-tiny).

MapTR's mmcv settings: ``optimizer = AdamW(lr=6e-4, weight_decay=0.01)`` with
``paramwise_cfg.custom_keys = {'img_backbone': lr_mult 0.1}``, and
``lr_config = CosineAnnealing(warmup='linear', warmup_iters=500, warmup_ratio=1/3,
min_lr_ratio=1e-3)``, stepped per iteration. The schedule here is a pure function of the step,
so resuming needs nothing but the step count.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from insmapper_ros.training.config import TrainConfig

BACKBONE_PREFIX = 'backbone.'


def lr_factor(step: int, config: TrainConfig) -> float:
    """Multiplier of the base lr at optimiser step ``step`` (0-based).

    Cosine annealing from 1 to ``min_lr_ratio`` over ``max_steps`` (mmcv
    ``annealing_cos``), times mmcv's linear warm-up factor
    ``1 - (1 - step / warmup_steps) * (1 - warmup_ratio)`` during the first ``warmup_steps``.
    """
    progress = min(max(step, 0), config.max_steps) / config.max_steps
    cosine = config.min_lr_ratio + (1.0 - config.min_lr_ratio) * 0.5 * (
        1.0 + math.cos(math.pi * progress))
    if step < config.warmup_steps:
        return cosine * (1.0 - (1.0 - step / config.warmup_steps) * (1.0 - config.warmup_ratio))
    return cosine


def build_optimizer(model: nn.Module, config: TrainConfig) -> torch.optim.AdamW:
    """AdamW over the trainable parameters, backbone at ``lr * backbone_lr_mult``.

    Each group keeps its base lr under ``initial_lr``; :func:`set_lr` scales from it.
    Frozen parameters (``requires_grad`` False, e.g. the stem and stage 1) are left out.
    """
    backbone, rest = [], []
    for name, param in model.named_parameters():
        if not param.requires_grad:
            continue
        # DistributedDataParallel prefixes names with 'module.'.
        bare = name.removeprefix('module.')
        (backbone if bare.startswith(BACKBONE_PREFIX) else rest).append(param)
    groups = [{'params': rest, 'lr': config.lr, 'initial_lr': config.lr, 'name': 'head'}]
    if backbone:
        lr = config.lr * config.backbone_lr_mult
        groups.append({'params': backbone, 'lr': lr, 'initial_lr': lr, 'name': 'backbone'})
    # fused: one kernel for all parameters (CPU and CUDA); the per-tensor loop costs as much
    # as a small model's forward pass on CPU.
    return torch.optim.AdamW(groups, lr=config.lr, weight_decay=config.weight_decay, fused=True)


def set_lr(optimizer: torch.optim.Optimizer, step: int, config: TrainConfig) -> float:
    """Set every group's lr for ``step``; returns the head (first group) lr."""
    factor = lr_factor(step, config)
    for group in optimizer.param_groups:
        group['lr'] = group['initial_lr'] * factor
    return optimizer.param_groups[0]['lr']
