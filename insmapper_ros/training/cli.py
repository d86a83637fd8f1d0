"""``insmapper train``: train a model on bags (one process, or one per GPU under torchrun).

Example (the shipped small model, see docs/training.md)::

    insmapper train --config insmapper_ros/config/train_small.yaml \
        --train data/worlds/train --val data/worlds/val --out runs/small

    torchrun --nproc_per_node 8 -m insmapper_ros.cli train --config paper_r50 ...

``--train`` / ``--val`` take bag directories or folders of bags. ``--resume`` continues the run
in ``--out`` from its newest training state (or from the state file given).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from insmapper_ros.bags.frames import expand_bags
from insmapper_ros.devices import TRAIN_PRECISIONS
from insmapper_ros.errors import InsMapperError


def _interrupt(signum: int, frame: object) -> None:
    """SIGTERM handler: stop like Ctrl-C, so the trainer saves its state first.

    Further SIGTERMs are ignored from here on, so that a second one (a supervisor that
    repeats it) cannot cut the state save short.
    """
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt(f'signal {signum}')


def build_parser() -> argparse.ArgumentParser:
    """Command-line options of ``insmapper train``."""
    p = argparse.ArgumentParser(
        prog='insmapper train',
        description='Train InsMapper on bags with ground truth (AdamW, warm-up + cosine, '
                    'deep supervision, photometric augmentation, checkpoints, exact resume).')
    p.add_argument('--config', default='small',
                   help='model preset (small, paper_r50), model YAML or training YAML (small)')
    p.add_argument('--train', nargs='+', type=Path, required=True, metavar='BAG',
                   help='training bags or folders of bags')
    p.add_argument('--val', nargs='*', type=Path, default=[], metavar='BAG',
                   help='validation bags or folders of bags')
    p.add_argument('--out', type=Path, required=True, help='run folder, e.g. runs/<name>')
    p.add_argument('--resume', nargs='?', const='', default=None, metavar='STATE',
                   help='continue from the newest state in --out (or from STATE)')
    p.add_argument('--init', type=Path, default=None, metavar='CHECKPOINT',
                   help='start from the weights of this model checkpoint (*.safetensors) '
                        'with a fresh optimizer and schedule (fine-tuning; the config may '
                        'differ in queries, decoder, classes and aux, e.g. InsMapper from an '
                        'imported MapTR checkpoint: tensors that fit are taken, the rest start '
                        'fresh and are named); ignored with --resume')
    p.add_argument('--allow-config-change', action='store_true',
                   help='resume a state written under another model config whose tensors '
                        'keep their shapes (e.g. a new input size); not an exact resume')
    p.add_argument('--cache-dir', type=Path, default=None,
                   help='decoded-frame cache (default: runs/cache next to --out)')
    p.add_argument('--steps', type=int, help='override train.max_steps')
    p.add_argument('--batch-size', type=int, help='override train.batch_size (per process)')
    p.add_argument('--lr', type=float, help='override train.lr')
    p.add_argument('--warmup-steps', type=int, help='override train.warmup_steps')
    p.add_argument('--seed', type=int, help='override train.seed')
    p.add_argument('--checkpoint-every', type=int, help='override train.checkpoint_every')
    p.add_argument('--val-every', type=int, help='override train.val_every')
    p.add_argument('--log-every', type=int, help='override train.log_every')
    p.add_argument('--precision', choices=TRAIN_PRECISIONS,
                   help='override train.precision')
    p.add_argument('--stop-at', type=int, default=None,
                   help='stop after this many total steps (the schedule keeps max_steps)')
    p.add_argument('--device', default='auto', help='auto, cpu or cuda')
    p.add_argument('--threads', type=int, default=None, help='torch CPU threads')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


_OVERRIDES = {'steps': 'max_steps', 'batch_size': 'batch_size', 'lr': 'lr',
              'warmup_steps': 'warmup_steps', 'seed': 'seed',
              'checkpoint_every': 'checkpoint_every', 'val_every': 'val_every',
              'log_every': 'log_every', 'precision': 'precision'}


def main(argv: list[str] | None = None) -> int:
    """Train; returns the exit status.

    0 on success, 1 on an error (printed), 3 on a non-finite loss, 130 when interrupted
    (SIGINT / SIGTERM; the current state is saved first).
    """
    args = build_parser().parse_args(argv)
    import torch
    from tqdm import tqdm

    from insmapper_ros.training.config import load_train_config
    from insmapper_ros.training.dataset import BagDataset
    from insmapper_ros.training.distributed import cleanup, init_distributed
    from insmapper_ros.training.trainer import NonFiniteLossError, Trainer

    if args.threads:
        torch.set_num_threads(args.threads)
    signal.signal(signal.SIGTERM, _interrupt)
    info = None
    try:
        model_config, train_config = load_train_config(args.config)
        changes = {field: getattr(args, opt) for opt, field in _OVERRIDES.items()
                   if getattr(args, opt) is not None}
        train_config = train_config.replace(**changes)
        info = init_distributed(args.device)
        cache = args.cache_dir if args.cache_dir is not None else args.out.parent / 'cache'
        show = info.is_main and not args.no_progress
        train_bags, val_bags = expand_bags(args.train), expand_bags(args.val)
        with tqdm(desc='decoding frames', unit='frame', disable=not show,
                  file=sys.stderr) as bar:
            train_set = BagDataset(train_bags, model_config, cache, bar.update)
            val_set = BagDataset(val_bags, model_config, cache, bar.update) if val_bags else None
        if info.is_main:
            print(f'{len(train_set)} training frames from {len(train_bags)} bags'
                  + (f', {len(val_set)} validation frames' if val_set else '')
                  + f'; {info.world_size} process(es) on {info.device}', file=sys.stderr)
        trainer = Trainer(model_config, train_config, train_set, args.out, val_set, info,
                          show_progress=show)
        resume = None
        if args.resume is not None:
            resume = Path(args.resume) if args.resume else args.out
        result = trainer.train(resume, args.stop_at, args.allow_config_change,
                               init=args.init)
    except NonFiniteLossError as err:
        print(f'error: {err}', file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f'interrupted; the state is saved in {args.out / "checkpoints"} (--resume)',
              file=sys.stderr)
        return 130
    except InsMapperError as err:
        print(f'error: {err}', file=sys.stderr)
        return 1
    finally:
        if info is not None:
            cleanup(info)
    if info.is_main:
        text = ', '.join(f'{k} {v:.4f}' for k, v in result.losses.items() if '.' not in k)
        print(f'done: step {result.step}; {text}; checkpoint {result.checkpoint}')
        if result.val is not None:
            print(f'validation mAP {result.val["mAP"]:.4f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
