"""Training configuration: a frozen dataclass, YAML files that pair it with a model config.

A training YAML (``insmapper_ros/config/train_*.yaml``) has two top-level keys::

    model: small            # a preset name, a model YAML path, or a mapping merged over
                            # the preset named by its 'preset' key (default paper_r50)
    train:                  # TrainConfig fields; missing ones take the defaults below
      max_steps: 20000

Defaults are MapTR-tiny's schedule (docs/spec/model.md section 5): AdamW lr 6e-4, weight decay
0.01, backbone lr x 0.1, 500-iteration linear warm-up from lr / 3, cosine to lr * 1e-3, grad clip
35, photometric distortion on.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from insmapper_ros.devices import TRAIN_PRECISIONS as PRECISIONS
from insmapper_ros.errors import ConfigError
from insmapper_ros.model.config import (
    PRESETS,
    ModelConfig,
    config_from_dict,
    config_to_dict,
    load_config,
    preset,
)
from insmapper_ros.model.config import _from_dict as _dataclass_from_dict


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser, schedule, batching, augmentation and bookkeeping of one training run.

    Attributes:
        lr: peak learning rate of AdamW (MapTR 6e-4 at batch 32).
        weight_decay: AdamW weight decay (0.01), applied to every parameter as in MapTR.
        backbone_lr_mult: learning-rate factor of parameters under ``backbone.`` (0.1).
        warmup_steps: linear warm-up length in optimiser steps (MapTR 500).
        warmup_ratio: lr factor at step 0 of the warm-up (mmcv ``warmup_ratio`` 1/3).
        min_lr_ratio: lr factor at the end of the cosine (mmcv ``min_lr_ratio`` 1e-3).
        max_steps: total optimiser steps.
        batch_size: samples per step and process.
        grad_clip: max L2 norm of all gradients (35); 0 disables clipping.
        seed: seeds weights, sample order, augmentation and target permutations.
        precision: ``auto`` (bf16 autocast on CUDA when supported, else fp16; on a CPU bf16
            where it has AVX512-BF16 / AMX, else fp32),
            ``fp32``, ``bf16`` (CPU or CUDA) or ``fp16`` (CUDA only).
        photometric: photometric distortion of the training images (MapTR: on).
        grid_mask: GridMask (ratio 0.5, p 0.7, MapTR: on); off by default here: on our small
            CPU runs it slowed convergence more than it regularised.
        feature_cache: 0 trains the backbone; k > 0 freezes it and computes its output once
            per frame and photometric variant, k variants per frame
            (:mod:`insmapper_ros.training.feature_cache`); not with ``grid_mask``.
        feature_cache_mb: memory bound of the cached backbone outputs in MiB; beyond it they
            are computed on every use.
        checkpoint_every: steps between checkpoints (one is always written at the end).
        log_every: steps between CSV log rows.
        val_every: steps between validation passes (0 = only at the end, when val bags exist).
        keep_checkpoints: how many step checkpoints to keep (older ones are deleted; 0 keeps
            all). The last one is always kept.
    """

    lr: float = 6e-4
    weight_decay: float = 0.01
    backbone_lr_mult: float = 0.1
    warmup_steps: int = 500
    warmup_ratio: float = 1.0 / 3.0
    min_lr_ratio: float = 1e-3
    max_steps: int = 1000
    batch_size: int = 4
    grad_clip: float = 35.0
    seed: int = 0
    precision: str = 'auto'
    photometric: bool = True
    grid_mask: bool = False
    feature_cache: int = 0
    feature_cache_mb: int = 4096
    checkpoint_every: int = 500
    log_every: int = 10
    val_every: int = 0
    keep_checkpoints: int = 3

    def __post_init__(self) -> None:
        """Validate ranges, naming the bad value."""
        for name in ('lr', 'max_steps', 'batch_size', 'checkpoint_every', 'log_every'):
            if not getattr(self, name) > 0:
                raise ConfigError(f'train.{name} = {getattr(self, name)!r} must be > 0')
        for name in ('weight_decay', 'backbone_lr_mult', 'warmup_steps', 'grad_clip',
                     'val_every', 'keep_checkpoints', 'seed', 'feature_cache',
                     'feature_cache_mb'):
            if getattr(self, name) < 0:
                raise ConfigError(f'train.{name} = {getattr(self, name)!r} must be >= 0')
        for name in ('warmup_ratio', 'min_lr_ratio'):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ConfigError(f'train.{name} = {getattr(self, name)!r} must be in (0, 1]')
        if self.feature_cache and self.grid_mask:
            raise ConfigError('train.feature_cache needs train.grid_mask off: the cached '
                              'backbone output cannot see a fresh mask on every step')
        if self.precision not in PRECISIONS:
            raise ConfigError(f'train.precision = {self.precision!r} is not one of '
                              f'{list(PRECISIONS)}')

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with fields replaced."""
        return dataclasses.replace(self, **changes)


def train_config_from_dict(data: dict[str, Any]) -> TrainConfig:
    """A :class:`TrainConfig` from a mapping; unknown keys raise :class:`ConfigError`."""
    try:
        return _dataclass_from_dict(TrainConfig, data, 'train')
    except TypeError as err:
        raise ConfigError(f'invalid train config: {err}') from err


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def resolve_model(spec: Any) -> ModelConfig:
    """A model config from a preset name, a model YAML path or a mapping over a preset.

    Raises:
        ConfigError: for an unknown preset, an unreadable file or a bad mapping.
    """
    if isinstance(spec, str):
        if spec in PRESETS:
            return preset(spec)
        return load_config(spec)
    if isinstance(spec, dict):
        # Over a named preset's values; a full resolved dict (e.g. a run's config.yaml) may
        # carry a custom preset name and then stands on its own.
        name = spec.get('preset', 'paper_r50')
        if name not in PRESETS:
            return config_from_dict(spec)
        return config_from_dict(_merge(config_to_dict(preset(name)), spec))
    raise ConfigError(f'model must be a preset name, a YAML path or a mapping, got {spec!r}')


def load_train_config(spec: str | Path) -> tuple[ModelConfig, TrainConfig]:
    """Resolve ``--config``: a preset name, a model YAML, or a training YAML.

    A YAML file with a top-level ``train`` or ``model`` key is a training YAML; any other
    YAML is a model config (with default training settings).

    Raises:
        ConfigError: unknown preset, missing or malformed file, unknown keys.
    """
    text = str(spec)
    if text in PRESETS:
        return preset(text), TrainConfig()
    path = Path(text)
    if not path.is_file():
        raise ConfigError(f'--config {text!r} is neither a model preset {sorted(PRESETS)} nor '
                          'a file')
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f'cannot read config {text!r}: {err}') from err
    if not isinstance(data, dict):
        raise ConfigError(f'config {text!r} must be a mapping')
    if 'train' not in data and 'model' not in data:
        return config_from_dict(data), TrainConfig()
    unknown = sorted(set(data) - {'model', 'train'})
    if unknown:
        raise ConfigError(f'training config {text!r}: unknown top-level keys {unknown}; '
                          "known: ['model', 'train']")
    model_spec = data.get('model', 'paper_r50')
    if isinstance(model_spec, str) and model_spec not in PRESETS:
        model_spec = str((path.parent / model_spec).resolve())
    return resolve_model(model_spec), train_config_from_dict(data.get('train') or {})


def save_train_config(model: ModelConfig, train: TrainConfig, path: str | Path) -> None:
    """Write the resolved pair as a training YAML that reloads identically."""
    data = {'model': config_to_dict(model), 'train': config_to_dict(train)}
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False))
