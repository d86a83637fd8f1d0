"""The eight-frame learning test: how fast the image pathway of a recipe learns, in minutes.

Eight frames of eight different procedural training worlds (seeds 0-7, one pose each, 704x396
like the training bags), batch 2, 150 optimiser steps from fresh weights (or a pretrained
backbone, as the recipe says), one thread; then Chamfer mAP on those eight frames. A model that
ignores its images cannot score here beyond the prior of eight different scenes, and one frame
alone is memorised by any recipe, so this measures how well the images drive the map::

    python benchmarks/eight_frame.py --config insmapper_ros/config/train_small_lite.yaml
    python benchmarks/eight_frame.py --config insmapper_ros/config/train_small.yaml

The schedule is the recipe's (lr, clip, precision, backbone lr) with ``--steps`` steps, a warm-up
of ``--warmup`` steps and the cosine over ``--steps``; ``--set key=value`` overrides a train field
(``--set lr=3e-3``). ``--heldout DIR`` also scores the trained model on the frames of the bags
under DIR (e.g. ``insmapper make-worlds --seeds 200000:200008 --poses 1 --out DIR``: scenes it
never saw). ``--depth`` renders the eight worlds with their depth images (``make-worlds
--depth``), which a recipe with ``aux.depth_weight`` > 0 needs; the images are the same as
without, so the runs compare with those on depth-free worlds (held-out bags need no depth).
Prints one line per evaluation and the wall time.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

DEFAULT_CONFIG = 'insmapper_ros/config/train_small_lite.yaml'


def _parse_override(text: str) -> tuple[str, str]:
    key, sep, value = text.partition('=')
    if not sep or not key:
        raise argparse.ArgumentTypeError(f'--set wants key=value, got {text!r}')
    return key, value


def run(config: str, steps: int = 150, warmup: int = 20, threads: int = 1,
        worlds: Path | None = None, overrides: dict[str, str] | None = None,
        seed: int = 0, heldout: Path | None = None, depth: bool = False) -> dict[str, float]:
    """Train a recipe on the eight frames and score it on them.

    Args:
        config: preset, model YAML or training YAML.
        steps: optimiser steps (the cosine spans them).
        warmup: linear warm-up steps.
        threads: torch CPU threads.
        worlds: a folder with the eight rendered worlds (rendered into a temporary folder when
            None or missing).
        overrides: train-config fields as strings, parsed with the field's type.
        seed: train.seed (weights, sample order, augmentation).
        heldout: a folder of bags to score the trained model on as well.
        depth: render the eight worlds with depth images (when they are rendered here).

    Returns:
        ``map``, per-class ``ap_<name>``, ``seconds`` (training wall time), ``s_per_step`` and
        the last step's last-layer and auxiliary loss terms as ``last_<loss key>``; with
        ``heldout`` also ``heldout_map`` and ``heldout_frames``.
    """
    import dataclasses

    import torch

    from insmapper_ros.bags.frames import expand_bags
    from insmapper_ros.convert.make_worlds import main as make_worlds
    from insmapper_ros.errors import ConfigError
    from insmapper_ros.training.config import load_train_config
    from insmapper_ros.training.dataset import BagDataset
    from insmapper_ros.training.trainer import Trainer
    from insmapper_ros.training.validate import validate

    torch.set_num_threads(threads)
    model_config, train_config = load_train_config(config)
    types = {f.name: f.type for f in dataclasses.fields(train_config)}
    changes = {}
    for key, value in (overrides or {}).items():
        if key not in types:
            raise SystemExit(f'--set {key}: not a train field ({", ".join(sorted(types))})')
        kind = {'int': int, 'float': float, 'bool': lambda v: v.lower() in ('1', 'true'),
                'str': str}[str(types[key]).replace("'", '')]
        try:
            changes[key] = kind(value)
        except ValueError:
            raise SystemExit(f'--set {key}={value}: not a {types[key]}') from None
    try:
        train_config = train_config.replace(
            max_steps=steps, warmup_steps=warmup, batch_size=2, seed=seed,
            checkpoint_every=10 ** 9, log_every=10 ** 9, val_every=10 ** 9, keep_checkpoints=0,
            **changes)
    except ConfigError as err:
        raise SystemExit(f'--set: {err}') from None
    with tempfile.TemporaryDirectory() as tmp:
        folder = worlds if worlds is not None else Path(tmp) / 'worlds'
        if not any(folder.glob('*/metadata.yaml')):
            code = make_worlds(['--seeds', '0:8', '--poses', '1', '--out', str(folder),
                                '--quiet', *(['--depth'] if depth else [])])
            if code != 0:
                raise SystemExit('rendering the eight worlds failed')
        bags = expand_bags([folder])
        dataset = BagDataset(bags, model_config, Path(tmp) / 'cache')
        if len(dataset) != 8:
            raise SystemExit(f'{folder}: expected 8 frames, found {len(dataset)}')
        trainer = Trainer(model_config, train_config, dataset, Path(tmp) / 'run',
                          show_progress=False)
        start = time.perf_counter()
        last = trainer.train().losses
        seconds = time.perf_counter() - start
        result = validate(trainer.model, dataset, torch.device('cpu'))
        held = None
        if heldout is not None:
            held_set = BagDataset(expand_bags([heldout]), model_config, Path(tmp) / 'cache')
            held = (validate(trainer.model, held_set, torch.device('cpu')).mean_ap,
                    len(held_set))
    scores = {'map': result.mean_ap, 'seconds': seconds, 's_per_step': seconds / steps}
    scores.update({f'last_{k}': v for k, v in last.items() if k.startswith('loss')})
    if held is not None:
        scores['heldout_map'], scores['heldout_frames'] = held
    for name, ap in zip(result.class_names, result.ap_per_class, strict=True):
        scores[f'ap_{name}'] = float(ap)
    return scores


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--config', default=DEFAULT_CONFIG,
                        help='preset, model or training YAML (default: %(default)s)')
    parser.add_argument('--steps', type=int, default=150)
    parser.add_argument('--warmup', type=int, default=20)
    parser.add_argument('--threads', type=int, default=1)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--worlds', type=Path, default=None,
                        help='keep the rendered worlds here (reused on the next run)')
    parser.add_argument('--heldout', type=Path, default=None,
                        help='also score the trained model on the bags under this folder')
    parser.add_argument('--depth', action='store_true',
                        help='render the eight worlds with depth images (aux.depth_weight)')
    parser.add_argument('--set', dest='overrides', action='append', type=_parse_override,
                        default=[], metavar='KEY=VALUE', help='override a train field')
    args = parser.parse_args(argv)
    scores = run(args.config, args.steps, args.warmup, args.threads, args.worlds,
                 dict(args.overrides), args.seed, args.heldout, args.depth)
    per_class = ' '.join(f'{k[3:]} {v:.3f}' for k, v in scores.items() if k.startswith('ap_'))
    sets = ' '.join(f'{k}={v}' for k, v in args.overrides)
    held = (f'; held-out mAP {scores["heldout_map"]:.3f} ({scores["heldout_frames"]} frames)'
            if 'heldout_map' in scores else '')
    print(f'{args.config} {sets} steps {args.steps} seed {args.seed}: mAP {scores["map"]:.3f} '
          f'({per_class}){held}; {scores["seconds"]:.0f} s, {scores["s_per_step"]:.2f} s/step, '
          f'{args.threads} thread(s); last step: '
          + ' '.join(f'{k[5:]} {v:.4g}' for k, v in scores.items() if k.startswith('last_')))
    return 0


if __name__ == '__main__':
    sys.exit(main())
