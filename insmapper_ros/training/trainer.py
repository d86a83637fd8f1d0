"""The training loop (docs/spec/model.md section 5): AdamW, warm-up + cosine, deep supervision.

Determinism: the weights come from ``torch.manual_seed(seed)``; the sample order of epoch ``e``
from :class:`~torch.utils.data.DistributedSampler` with ``seed`` (``set_epoch(e)``); each
sample's augmentation and polygon-shift subset from ``SeedSequence([seed, epoch, index])``;
GridMask from ``SeedSequence([seed, step, rank])``; dropout and random blocking from the torch
generator, whose state goes into the training-state file. Everything else is a function of the
step, so ``--resume`` continues bit-exactly on the same device and thread count.

Run folder (``out``)::

    config.yaml                    resolved model + train config
    run.json                       code revision, bags, world size, torch version
    train.csv                      step, epoch, lr, grad_norm, every loss, samples/s, elapsed
    val.csv                        step, mAP, AP per class (when validation bags are given)
    checkpoints/step_XXXXXXX.safetensors   model (insmapper_ros.model.checkpoint format)
    checkpoints/step_XXXXXXX.state.pt      optimizer, step, torch RNG states
    model.safetensors              the final model

Optional MapTRv2 aids: with ``aux.bev_seg_classes`` > 0 in the model config, ``loss_seg``
(:mod:`insmapper_ros.training.bev_seg`) joins the total; with ``aux.pv_seg_weight`` > 0,
``loss_pv_seg`` (:mod:`insmapper_ros.training.pv_seg`) does; with ``aux.depth_weight`` > 0,
``loss_depth`` (:mod:`insmapper_ros.training.depth`) does; with ``aux.one_to_many_groups`` > 0,
the ``o2m.*`` losses of the one-to-many queries (:mod:`insmapper_ros.training.one_to_many`)
and their weighted sum ``o2m.loss`` do.

Deviations from MapTR: single-process GT normalisation per rank (no ``reduce_mean`` of the
positive count across ranks); the loss check all-reduces one finite flag per step.
"""

from __future__ import annotations

import csv
import json
import sys
import time
from collections.abc import Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DistributedSampler

from insmapper_ros.errors import CheckpointError, ConfigError, DataError, InsMapperError
from insmapper_ros.model.backbone import load_pretrained
from insmapper_ros.model.checkpoint import code_revision, load_state, read_checkpoint
from insmapper_ros.model.checkpoint import save_checkpoint as save_model
from insmapper_ros.model.config import ModelConfig, config_from_dict, config_to_dict
from insmapper_ros.model.insmapper import build_model
from insmapper_ros.model.mapper import cpu_has_fast_bf16
from insmapper_ros.model.outputs import DEPTH, PV_SEG, ModelOutput
from insmapper_ros.model.postprocess import bev_range_of
from insmapper_ros.training.augment import grid_mask
from insmapper_ros.training.bev_seg import bev_seg_loss
from insmapper_ros.training.config import TrainConfig, save_train_config
from insmapper_ros.training.dataset import BagDataset, collate
from insmapper_ros.training.depth import depth_loss
from insmapper_ros.training.distributed import DistInfo, barrier, unwrap, wrap_model
from insmapper_ros.training.feature_cache import BackboneFeatureCache, freeze_backbone
from insmapper_ros.training.losses import SetCriterion
from insmapper_ros.training.one_to_many import OneToManyCriterion
from insmapper_ros.training.pv_seg import pv_seg_loss
from insmapper_ros.training.schedule import build_optimizer, set_lr

# State-dict prefixes of the optional convergence aids, which --init may add or drop.
AUX_PREFIXES = ('one_to_many.', 'bev_seg_head.', 'pv_seg_head.', 'depth_head.')
# --init across configs: the sections that may differ, and the tensors that must fit regardless
INIT_MODULE_SECTIONS = ('preset', 'num_classes', 'queries', 'decoder', 'aux')
IMAGE_PATHWAY_PREFIXES = ('backbone.', 'neck.', 'view_transform.')
# backbone fields that change how it trains, not its tensors
_TRAINING_ONLY_BACKBONE = ('frozen_stages', 'norm_eval', 'pretrained')


@dataclass(frozen=True)
class InitReport:
    """What :meth:`Trainer.init_weights` did with a checkpoint's tensors.

    Attributes:
        taken: this model's tensors loaded from the checkpoint.
        fresh: this model's tensors the checkpoint could not give (new modules, other shapes).
        unused: the checkpoint's tensors this model has no place for.
    """

    taken: tuple[str, ...]
    fresh: tuple[str, ...]
    unused: tuple[str, ...]


def _init_view(config: ModelConfig) -> dict:
    """The config as --init compares it: without the backbone's training-only switches."""
    view = config_to_dict(config)
    view['backbone'] = {k: v for k, v in view['backbone'].items()
                        if k not in _TRAINING_ONLY_BACKBONE}
    return view


def _module_summary(names: Sequence[str]) -> str:
    """``decoder.layers.0.aggregation.* (12), cls_heads.1.* (2)``: tensors grouped by module."""
    if not names:
        return 'none'
    groups: dict[str, int] = {}
    for name in names:
        parts = name.split('.')
        key = '.'.join(parts[:3] if len(parts) > 3 else parts[:-1])
        groups[key] = groups.get(key, 0) + 1
    return ', '.join(f'{k}.* ({n})' for k, n in groups.items())


class NonFiniteLossError(InsMapperError):
    """A loss turned NaN or infinite; the message lists every loss term at that step."""


@dataclass
class TrainResult:
    """What a :meth:`Trainer.train` call ended with.

    Attributes:
        step: optimiser steps done in total.
        losses: the last step's losses (floats).
        checkpoint: the last checkpoint written.
        val: the last validation result as a dict (``EvalResult.as_dict``), if any.
    """

    step: int
    losses: dict[str, float]
    checkpoint: Path | None
    val: dict | None = field(default=None)


def _float_output(output: ModelOutput) -> ModelOutput:
    """Outputs in float32 so that the losses never run in reduced precision."""
    return output.map(lambda t: t.float())


def _autocast_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of a training precision on a device (None: plain fp32).

    ``auto`` is bf16 (or fp16 without bf16 support) on CUDA; on a CPU it is bf16 where the CPU
    has bf16 instructions (AVX512-BF16 or AMX: ``small_lite`` steps 1.5x faster and the
    eight-frame test as good, docs/training.md) and fp32 elsewhere.

    Raises:
        ConfigError: for ``fp16`` on a CPU (no fast CPU half-precision kernels).
    """
    if precision == 'fp32':
        return None
    if device.type != 'cuda':
        if precision == 'fp16':
            raise ConfigError('train.precision = fp16 needs CUDA; use bf16 or fp32 on a CPU')
        if precision == 'auto':
            return torch.bfloat16 if cpu_has_fast_bf16() else None
        return torch.bfloat16 if precision == 'bf16' else None
    if precision == 'auto':
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    return torch.bfloat16 if precision == 'bf16' else torch.float16


def latest_state(path: Path) -> Path:
    """The newest ``*.state.pt`` of a run folder (or ``path`` itself when it is a state file).

    Raises:
        CheckpointError: when there is none.
    """
    if path.is_file():
        return path
    states = sorted((path / 'checkpoints').glob('step_*.state.pt'))
    if not states:
        raise CheckpointError(f'no training state (checkpoints/step_*.state.pt) under {path}')
    return states[-1]


class Trainer:
    """Trains one model on a :class:`BagDataset`.

    Args:
        model_config: the network.
        train_config: optimiser, schedule, batching, augmentation, bookkeeping.
        train_set: training frames.
        out_dir: run folder (created).
        val_set: optional validation frames.
        info: this process's place in the process group.
        show_progress: a tqdm bar on stderr (rank 0).
    """

    def __init__(self, model_config: ModelConfig, train_config: TrainConfig,
                 train_set: BagDataset, out_dir: str | Path, val_set: BagDataset | None = None,
                 info: DistInfo | None = None, show_progress: bool = True) -> None:
        self.model_config = model_config
        self.config = train_config
        self.train_set = train_set
        self.val_set = val_set
        self.out = Path(out_dir)
        self.info = info if info is not None else DistInfo()
        self.show_progress = show_progress and self.info.is_main
        torch.manual_seed(train_config.seed)
        model = build_model(model_config)
        if model_config.backbone.pretrained:  # --resume and --init then replace these weights
            load_pretrained(model.backbone)
        self.feature_cache = None
        if train_config.feature_cache:
            freeze_backbone(model.backbone)  # before the optimizer: no backbone group
            self.feature_cache = BackboneFeatureCache(
                model.backbone, train_config.feature_cache_mb * 2 ** 20)
        self.model = wrap_model(model.train(), self.info)
        self.optimizer = build_optimizer(self.model, train_config)
        self.criterion = SetCriterion(bev_range=bev_range_of(model_config.bev_range_m))
        aux = model_config.aux
        self.one_to_many = (OneToManyCriterion(self.criterion, aux.one_to_many_groups,
                                               aux.one_to_many_weight)
                            if aux.one_to_many_groups else None)
        self.autocast_dtype = _autocast_dtype(train_config.precision, self.info.device)
        self.scaler = torch.amp.GradScaler(
            'cuda', enabled=self.autocast_dtype == torch.float16)
        self.sampler = DistributedSampler(train_set, num_replicas=self.info.world_size,
                                          rank=self.info.rank, shuffle=True,
                                          seed=train_config.seed, drop_last=True)
        self.steps_per_epoch = len(self.sampler) // train_config.batch_size
        if self.steps_per_epoch < 1:
            raise DataError(f'{len(train_set)} training frames are fewer than one batch of '
                            f'{train_config.batch_size} x {self.info.world_size} processes')
        self.step = 0
        self._epoch_order: tuple[int, list[int]] = (-1, [])

    # -- state -------------------------------------------------------------------------------

    def save(self) -> Path:
        """Write the model checkpoint and the training state at the current step (rank 0)."""
        folder = self.out / 'checkpoints'
        stem = folder / f'step_{self.step:07d}'
        if self.info.is_main:
            folder.mkdir(parents=True, exist_ok=True)
            save_model(unwrap(self.model), stem.with_suffix('.safetensors'))
            state = {'step': self.step, 'optimizer': self.optimizer.state_dict(),
                     'scaler': self.scaler.state_dict(), 'torch_rng': torch.get_rng_state(),
                     'cuda_rng': (torch.cuda.get_rng_state_all()
                                  if torch.cuda.is_available() else []),
                     'model_config': json.dumps(config_to_dict(self.model_config))}
            partial = stem.with_suffix('.state.pt.partial')
            torch.save(state, partial)
            partial.replace(stem.with_suffix('.state.pt'))  # never a torn state file
            self._prune(folder)
        barrier(self.info)
        return stem.with_suffix('.safetensors')

    def _prune(self, folder: Path) -> None:
        keep = self.config.keep_checkpoints
        if keep <= 0:
            return
        for old in sorted(folder.glob('step_*.state.pt'))[:-keep]:
            old.unlink()
            old.with_name(old.name.replace('.state.pt', '.safetensors')).unlink(missing_ok=True)

    def load(self, state_path: Path, allow_config_change: bool = False) -> None:
        """Restore weights, optimizer, scaler, step and RNG from a training-state file.

        Args:
            state_path: a ``*.state.pt`` file or a run folder (its newest state).
            allow_config_change: accept a state written under another model config as long
                as every weight and optimizer tensor keeps its shape (e.g. a changed input
                size); the run then no longer continues exactly.

        Raises:
            CheckpointError: missing files, or a state of another model config (unless
                allowed), or tensors whose shapes differ.
        """
        state_path = latest_state(Path(state_path))
        weights = state_path.with_name(state_path.name.replace('.state.pt', '.safetensors'))
        try:
            state = torch.load(state_path, map_location='cpu', weights_only=True)
        except (OSError, RuntimeError) as err:
            raise CheckpointError(f'cannot read training state {state_path}: {err}') from err
        # Compared after parsing, so that a state written before a config field was added
        # (it then takes its default) still resumes.
        try:
            stored = config_to_dict(config_from_dict(json.loads(state['model_config'])))
        except (ValueError, InsMapperError):
            stored = None
        if stored != config_to_dict(self.model_config) and not allow_config_change:
            raise CheckpointError(f'{state_path} was written for another model config '
                                  f'({state["model_config"]}); pass allow_config_change '
                                  '(--allow-config-change) to continue under this one')
        load_state(unwrap(self.model), read_checkpoint(weights).state_dict, str(weights))
        self.optimizer.load_state_dict(state['optimizer'])
        self.scaler.load_state_dict(state['scaler'])
        torch.set_rng_state(state['torch_rng'])
        if state['cuda_rng'] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state['cuda_rng'])
        self.step = int(state['step'])

    def init_weights(self, checkpoint: Path) -> InitReport:
        """Start from the weights of a model checkpoint (fine-tuning, a second phase).

        Only the weights are taken: optimizer, step and schedule start afresh (step 0, with
        warm-up), unlike :meth:`load`. Two cases:

        - The configs are equal except for ``aux`` (the convergence aids): the aids' own tensors
          (``one_to_many.*``, ``bev_seg_head.*``, ``pv_seg_head.*``, ``depth_head.*``) keep
          their fresh initialisation when the checkpoint lacks them and are dropped when this
          model has none; every other tensor must be there with its shape.
        - The configs differ in the query, decoder and head sections only (:data:`INIT_MODULE_
          SECTIONS`; e.g. an imported MapTR checkpoint into InsMapper with its inner-instance
          modules on, or another class count): the image pathway (input, backbone, neck, view
          transform) must match exactly and fit tensor for tensor; every other tensor is taken
          where name and shape fit, the rest starts fresh. The report names both lists.

        Returns:
            which tensors were taken, which start fresh and which were left unused.

        Raises:
            CheckpointError: an unreadable checkpoint, one of another image pathway or other
                config (outside the sections above), or tensors that do not fit.
        """
        stored = read_checkpoint(checkpoint)
        mine, theirs = _init_view(self.model_config), _init_view(stored.config)
        differing = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        outside = set(differing) - set(INIT_MODULE_SECTIONS)
        if outside:
            raise CheckpointError(
                f'{checkpoint} was written for another model config (differs in '
                f'{", ".join(differing)}); --init needs the same config, except in '
                f'{", ".join(INIT_MODULE_SECTIONS)}')
        own = unwrap(self.model).state_dict()
        state = dict(stored.state_dict)  # load_state casts fp16 to the model's dtype
        if not differing:
            load_state(unwrap(self.model), state, str(checkpoint))
            return InitReport(taken=tuple(sorted(state)), fresh=(), unused=())
        if set(differing) <= {'aux'}:
            foreign = sorted(k for k in set(own) ^ set(state) if not k.startswith(AUX_PREFIXES))
            if foreign:
                raise CheckpointError(f'{checkpoint}: tensors outside the aux modules do not '
                                      f'match the model: {foreign[:5]}')
        fits = {k for k, v in state.items() if k in own and own[k].shape == v.shape}
        pathway = sorted(k for k in set(own) | set(state)
                         if k.startswith(IMAGE_PATHWAY_PREFIXES) and k not in fits)
        if pathway:
            raise CheckpointError(f'{checkpoint}: the image pathway does not fit the model: '
                                  f'{pathway[:5]}')
        merged = {k: (state[k] if k in fits else v) for k, v in own.items()}
        load_state(unwrap(self.model), merged, str(checkpoint))
        report = InitReport(taken=tuple(sorted(fits)),
                            fresh=tuple(sorted(set(own) - fits)),
                            unused=tuple(sorted(set(state) - fits)))
        if self.info.is_main and (report.fresh or report.unused) and set(differing) - {'aux'}:
            print(f'[init] {checkpoint}: {len(report.taken)} tensors taken; fresh '
                  f'({len(report.fresh)}): {_module_summary(report.fresh)}; unused '
                  f'({len(report.unused)}): {_module_summary(report.unused)}')
        return report

    # -- the loop ----------------------------------------------------------------------------

    def _batch_indices(self, step: int) -> tuple[int, list[int]]:
        epoch, within = divmod(step, self.steps_per_epoch)
        if self._epoch_order[0] != epoch:
            self.sampler.set_epoch(epoch)
            self._epoch_order = (epoch, list(self.sampler))
        size = self.config.batch_size
        return epoch, self._epoch_order[1][within * size:(within + 1) * size]

    def _sample_seed(self, epoch: int, index: int) -> int:
        return int(np.random.SeedSequence([self.config.seed, epoch, index]).generate_state(1)[0])

    def _variant_seed(self, index: int, variant: int) -> int:
        """Photometric seed of a frame's cached variant: fixed for the whole run."""
        return int(np.random.SeedSequence([self.config.seed, index, variant, 1])
                   .generate_state(1)[0])

    def train_step(self) -> tuple[dict[str, float], float, float]:
        """One optimiser step; returns (losses, lr, grad norm).

        Raises:
            NonFiniteLossError: when any rank's total loss is not finite.
        """
        cfg, device = self.config, self.info.device
        epoch, indices = self._batch_indices(self.step)
        seeds = [self._sample_seed(epoch, i) for i in indices]
        variants = [seed % cfg.feature_cache if cfg.feature_cache else None for seed in seeds]
        samples = [self.train_set.sample(i, seed, cfg.photometric,
                                         None if v is None else self._variant_seed(i, v))
                   for i, seed, v in zip(indices, seeds, variants, strict=True)]
        images, projections, targets = collate(samples)
        images, projections = images.to(device), projections.to(device)
        if cfg.grid_mask:
            rng = np.random.default_rng([cfg.seed, self.step, self.info.rank])
            images = grid_mask(images, rng)
        lr = set_lr(self.optimizer, self.step, cfg)
        context = (torch.autocast(device.type, dtype=self.autocast_dtype)
                   if self.autocast_dtype is not None else nullcontext())
        with context:
            features = None
            if self.feature_cache is not None:
                features = self.feature_cache.features(list(zip(indices, variants, strict=True)),
                                                       images)
            output = self.model(images, projections, backbone_features=features)
        floated = _float_output(output)
        losses = self.criterion(floated, targets)
        if 'bev_seg' in output.extras:
            masks = torch.stack([s.bev_mask for s in samples])
            losses['loss_seg'] = bev_seg_loss(output.extras['bev_seg'], masks)
            losses['loss'] = losses['loss'] + losses['loss_seg']
        if PV_SEG in output.extras:
            masks = torch.stack([s.pv_mask for s in samples])
            losses['loss_pv_seg'] = pv_seg_loss(output.extras[PV_SEG], masks,
                                                self.model_config.aux.pv_seg_weight)
            losses['loss'] = losses['loss'] + losses['loss_pv_seg']
        if DEPTH in output.extras:
            depths = torch.stack([s.depth for s in samples])
            losses['loss_depth'] = depth_loss(output.extras[DEPTH], depths,
                                              self.model_config.aux.depth_weight)
            losses['loss'] = losses['loss'] + losses['loss_depth']
        if self.one_to_many is not None:
            losses.update(self.one_to_many(floated, targets))
            losses['loss'] = losses['loss'] + losses['o2m.loss']
        total = losses['loss']
        finite = torch.isfinite(total).to(torch.float32).reshape(1)
        if self.info.distributed:
            dist.all_reduce(finite, op=dist.ReduceOp.MIN)
        values = {k: float(v.detach()) for k, v in losses.items()}
        if finite.item() < 1.0:
            raise NonFiniteLossError(f'non-finite loss at step {self.step} (rank '
                                     f'{self.info.rank}): {values}')
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(total).backward()
        self.scaler.unscale_(self.optimizer)
        params = [p for p in self.model.parameters() if p.grad is not None]
        if cfg.grad_clip > 0:
            norm = float(torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip))
        else:
            norm = float(torch.linalg.vector_norm(
                torch.stack([p.grad.detach().norm() for p in params])))
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.step += 1
        return values, lr, norm

    def train(self, resume: str | Path | None = None, stop_at: int | None = None,
              allow_config_change: bool = False, init: str | Path | None = None
              ) -> TrainResult:
        """Train until ``max_steps`` (or ``stop_at``), checkpointing on the way and at the end.

        Args:
            resume: a run folder or a ``*.state.pt`` file to continue from.
            stop_at: stop after this many total steps (the schedule still spans
                ``max_steps``); for splitting a run.
            allow_config_change: see :meth:`load`.
            init: a model checkpoint to start from (:meth:`init_weights`); ignored when
                resuming, since the state already holds the weights.
        """
        if resume is not None:
            self.load(Path(resume), allow_config_change)
        elif init is not None:
            self.init_weights(Path(init))
        end = min(self.config.max_steps, stop_at if stop_at is not None else 1 << 62)
        if self.info.is_main:
            self._write_run_files(resume, init if resume is None else None)
        if self.feature_cache is not None and self.info.is_main:
            print(f'[feature cache] backbone frozen; its output is computed once per frame and '
                  f'variant ({self.config.feature_cache} per frame, at most '
                  f'{self.config.feature_cache_mb} MiB)', file=sys.stderr, flush=True)
        bar = self._progress_bar(end)
        log_file, writer = None, None
        last_losses: dict[str, float] = {}
        checkpoint, val = None, None
        tick, tick_step, start = time.perf_counter(), self.step, time.perf_counter()
        try:
            while self.step < end:
                last_losses, lr, norm = self.train_step()
                if bar is not None:
                    bar.update(1)
                if self.step % self.config.log_every == 0 or self.step == end:
                    now = time.perf_counter()
                    rate = ((self.step - tick_step) * self.config.batch_size
                            * self.info.world_size / max(now - tick, 1e-9))
                    tick, tick_step = now, self.step
                    if self.info.is_main:
                        if writer is None:
                            log_file, writer = self._open_csv(last_losses)
                        writer.writerow([self.step, (self.step - 1) // self.steps_per_epoch,
                                         f'{lr:.6g}', f'{norm:.4g}',
                                         *(f'{last_losses[k]:.5g}' for k in self._csv_keys),
                                         f'{rate:.3f}', f'{now - start:.1f}'])
                        log_file.flush()
                    if bar is not None:
                        bar.set_postfix(loss=f'{last_losses["loss"]:.3f}',
                                        cls=f'{last_losses["loss_cls"]:.3f}',
                                        pts=f'{last_losses["loss_pts"]:.3f}',
                                        lr=f'{lr:.2e}', sps=f'{rate:.2f}')
                if self.step % self.config.checkpoint_every == 0 and self.step < end:
                    checkpoint = self.save()
                if (self.val_set is not None and self.config.val_every
                        and self.step % self.config.val_every == 0 and self.step < end):
                    val = self._validate()
            if self.feature_cache is not None and self.info.is_main:
                cache = self.feature_cache
                print(f'[feature cache] {len(cache)} outputs held ({cache.bytes / 2 ** 20:.0f} '
                      f'MiB); hits {cache.hits}, misses {cache.misses} ({cache.uncached} over '
                      'the memory bound)', file=sys.stderr, flush=True)
            checkpoint = self.save()
            if self.val_set is not None:
                val = self._validate()
            if self.info.is_main and self.step >= self.config.max_steps:
                save_model(unwrap(self.model), self.out / 'model.safetensors')
        except KeyboardInterrupt:
            # Ctrl-C or SIGTERM (the CLI maps it): keep the steps done since the last
            # checkpoint, then stop.
            if self.step > 0:
                self.save()
            raise
        finally:
            if bar is not None:
                bar.close()
            if log_file is not None:
                log_file.close()
        return TrainResult(self.step, last_losses, checkpoint, val)

    # -- bookkeeping -------------------------------------------------------------------------

    def _validate(self) -> dict | None:
        from insmapper_ros.training.validate import validate

        result = None
        if self.info.is_main:
            # Validation must not move the training RNG, or a resumed run would diverge.
            with torch.random.fork_rng(devices=[]):
                result = validate(unwrap(self.model), self.val_set, self.info.device,
                                  autocast_dtype=self.autocast_dtype).as_dict()
            path = self.out / 'val.csv'
            names = list(result['classes'])
            new = not path.exists()
            with path.open('a', newline='') as handle:
                w = csv.writer(handle)
                if new:
                    w.writerow(['step', 'mAP', *(f'ap_{n}' for n in names)])
                w.writerow([self.step, f'{result["mAP"]:.4f}',
                            *(f'{result["classes"][n]["ap"]:.4f}' for n in names)])
            print(f'[val] step {self.step}: mAP {result["mAP"]:.4f} '
                  + ' '.join(f'{n} {result["classes"][n]["ap"]:.3f}' for n in names),
                  file=sys.stderr, flush=True)
        barrier(self.info)
        return result

    def _open_csv(self, losses: dict[str, float]):
        path = self.out / 'train.csv'
        keys = ['loss'] + sorted(k for k in losses if k != 'loss')
        new = not path.exists()
        handle = path.open('a', newline='')
        writer = csv.writer(handle)
        if new:
            writer.writerow(['step', 'epoch', 'lr', 'grad_norm', *keys, 'samples_per_s',
                             'elapsed_s'])
        self._csv_keys = keys
        return handle, writer

    def _progress_bar(self, end: int):
        if not self.show_progress:
            return None
        from tqdm import tqdm

        return tqdm(total=end, initial=self.step, unit='step', file=sys.stderr,
                    dynamic_ncols=True, mininterval=2.0)

    def _write_run_files(self, resume: str | Path | None, init: str | Path | None) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        save_train_config(self.model_config, self.config, self.out / 'config.yaml')
        run = {'code_revision': code_revision(), 'torch': torch.__version__,
               'world_size': self.info.world_size, 'device': str(self.info.device),
               'train_bags': self.train_set.bags, 'train_frames': len(self.train_set),
               'val_bags': self.val_set.bags if self.val_set is not None else [],
               'resumed_from': str(resume) if resume is not None else None,
               'initialised_from': str(init) if init is not None else None,
               'start_step': self.step, 'argv': sys.argv}
        name = 'run.json' if resume is None else f'run_resume_{self.step:07d}.json'
        (self.out / name).write_text(json.dumps(run, indent=2))
