"""Import MapTR's released checkpoints (hustvl/MapTR, mmcv format) into our checkpoint format.

``insmapper import-maptr CHECKPOINT.pth [--preset maptr_nano|maptr_tiny] --out model.safetensors``

The ``.pth`` file is read with ``torch.load(weights_only=True)``: only tensors, containers,
numbers and strings are unpickled (plus numpy scalars and dtypes, which mmcv's ``meta`` may
hold); a file whose pickle names any other object is refused before that object is created.
Every MapTR key is mapped by :data:`_RULES` (an explicit table, minGPT style), every shape is
checked against the preset's model, and every key that cannot be placed or is left over is
named. Nothing is written unless all of that succeeds (the file is written next to the target
and renamed).

Keys MapTR has that the model does not need: ``pts_bbox_head.code_weights`` (a loss weight) and
rows 1-3 of ``transformer.level_embeds`` (MapTR allocates 4 feature levels and uses one).
"""

from __future__ import annotations

import argparse
import pickle
import re
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from insmapper_ros.errors import CheckpointError, ConfigError
from insmapper_ros.model.checkpoint import load_state, save_checkpoint
from insmapper_ros.model.config import ModelConfig, preset
from insmapper_ros.model.insmapper import InsMapper, build_model

MAPTR_PRESETS = ('maptr_nano', 'maptr_tiny')
_HEAD = 'pts_bbox_head.'
_TF = _HEAD + 'transformer.'
_ENC = _TF + r'encoder\.layers\.(\d+)\.'
_DEC = _TF + r'decoder\.layers\.(\d+)\.'

# (MapTR key regex, our key template); the first full match wins.
_RULES: tuple[tuple[str, str], ...] = (
    (r'img_backbone\.(.+)', r'backbone.\1'),
    (r'img_neck\.lateral_convs\.0\.conv\.(weight|bias)', r'neck.lateral.\1'),
    (r'img_neck\.fpn_convs\.0\.conv\.(weight|bias)', r'neck.output.\1'),
    (_HEAD + r'bev_embedding\.weight', 'view_transform.bev_queries.weight'),
    (_HEAD + r'positional_encoding\.col_embed\.weight', 'view_transform.pos_x.weight'),
    (_HEAD + r'positional_encoding\.row_embed\.weight', 'view_transform.pos_y.weight'),
    (_HEAD + r'instance_embedding\.weight', 'queries.instance_embed.weight'),
    (_HEAD + r'pts_embedding\.weight', 'queries.point_embed.weight'),
    (_HEAD + r'cls_branches\.(\d+)\.(\d+)\.(weight|bias)', r'cls_heads.\1.layers.\2.\3'),
    (_HEAD + r'reg_branches\.(\d+)\.(\d+)\.(weight|bias)', r'decoder.reg_heads.\1.layers.\2.\3'),
    (_TF + r'cams_embeds', 'view_transform.cams_embeds'),
    (_TF + r'level_embeds', 'view_transform.level_embeds'),
    (_TF + r'reference_points\.(weight|bias)', r'reference_points.\1'),
    (_TF + r'can_bus_mlp\.(\w+)\.(weight|bias)', r'view_transform.can_bus_mlp.\1.\2'),
    (_ENC + r'attentions\.0\.(\w+)\.(weight|bias)', r'view_transform.layers.\1.self_attn.\2.\3'),
    (_ENC + r'attentions\.1\.attention\.(\w+)\.(weight|bias)',
     r'view_transform.layers.\1.cross_attn.\2.\3'),
    (_ENC + r'attentions\.1\.output_proj\.(weight|bias)',
     r'view_transform.layers.\1.cross_attn.output_proj.\2'),
    (_ENC + r'ffns\.0\.layers\.0\.0\.(weight|bias)', r'view_transform.layers.\1.ffn.0.\2'),
    (_ENC + r'ffns\.0\.layers\.1\.(weight|bias)', r'view_transform.layers.\1.ffn.3.\2'),
    (_ENC + r'norms\.0\.(weight|bias)', r'view_transform.layers.\1.norm1.\2'),
    (_ENC + r'norms\.1\.(weight|bias)', r'view_transform.layers.\1.norm2.\2'),
    (_ENC + r'norms\.2\.(weight|bias)', r'view_transform.layers.\1.norm3.\2'),
    (_DEC + r'attentions\.0\.attn\.(in_proj_weight|in_proj_bias)',
     r'decoder.layers.\1.self_attn.\2'),
    (_DEC + r'attentions\.0\.attn\.out_proj\.(weight|bias)',
     r'decoder.layers.\1.self_attn.out_proj.\2'),
    (_DEC + r'attentions\.1\.(\w+)\.(weight|bias)', r'decoder.layers.\1.cross_attn.\2.\3'),
    (_DEC + r'ffns\.0\.layers\.0\.0\.(weight|bias)', r'decoder.layers.\1.ffn.0.\2'),
    (_DEC + r'ffns\.0\.layers\.1\.(weight|bias)', r'decoder.layers.\1.ffn.3.\2'),
    (_DEC + r'norms\.0\.(weight|bias)', r'decoder.layers.\1.norm_self.\2'),
    (_DEC + r'norms\.1\.(weight|bias)', r'decoder.layers.\1.norm_cross.\2'),
    (_DEC + r'norms\.2\.(weight|bias)', r'decoder.layers.\1.norm_ffn.\2'),
)
_NOT_NEEDED = {_HEAD + 'code_weights': 'loss weight, not used at inference'}
_COMPILED = tuple((re.compile(pattern), template) for pattern, template in _RULES)
# numpy objects mmcv may leave in ``meta`` (e.g. hook messages); reconstructing them runs no code
_SCALAR = np._core.multiarray.scalar
_SAFE_NUMPY: list = [np.dtype, _SCALAR, (_SCALAR, 'numpy.core.multiarray.scalar')] + [
    type(np.dtype(t)) for t in ('f8', 'f4', 'i8', 'i4', 'b1')]


@dataclass(frozen=True)
class ImportReport:
    """What :func:`convert_state_dict` did.

    Attributes:
        preset: the preset the weights were loaded into.
        mapped: number of MapTR tensors placed into the model.
        not_needed: MapTR keys deliberately dropped, with the reason.
    """

    preset: str
    mapped: int
    not_needed: dict[str, str]


def map_key(maptr_key: str) -> str | None:
    """Our state-dict key for a MapTR key, or None when no rule places it."""
    for pattern, template in _COMPILED:
        if pattern.fullmatch(maptr_key):
            return pattern.sub(template, maptr_key)
    return None


def read_maptr_checkpoint(path: str | Path) -> dict[str, torch.Tensor]:
    """The ``state_dict`` of a MapTR/mmcv ``.pth`` file, read without unpickling code.

    Accepts ``{'meta', 'state_dict', 'optimizer'}`` (what mmcv's ``save_checkpoint`` writes) or a
    bare state dict of tensors.

    Raises:
        CheckpointError: missing file, truncated or not a torch file, a pickle that names
            objects other than tensors and plain containers, or no tensor state dict inside.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f'MapTR checkpoint {str(path)!r} does not exist')
    try:
        with torch.serialization.safe_globals(_SAFE_NUMPY):
            data = torch.load(str(path), map_location='cpu', weights_only=True)
    except pickle.UnpicklingError as err:
        raise CheckpointError(
            f'{str(path)!r} contains pickled Python objects other than tensors, containers and '
            f'numbers; refused without running them (torch.load weights_only=True): '
            f'{str(err).splitlines()[0]}') from err
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile) as err:
        raise CheckpointError(f'{str(path)!r} is not a readable torch checkpoint (truncated or '
                              f'another format): {err}') from err
    state = data.get('state_dict', data) if isinstance(data, dict) else None
    if not isinstance(state, dict) or not state or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        raise CheckpointError(f'{str(path)!r} holds no state dict of tensors (expected an mmcv '
                              "checkpoint {'meta', 'state_dict', 'optimizer'})")
    return state


def detect_preset(state: dict[str, torch.Tensor]) -> str:
    """``maptr_nano`` or ``maptr_tiny`` from the shapes of a MapTR state dict.

    Raises:
        CheckpointError: for a checkpoint of another architecture, naming what it found.
    """
    gkt = _TF + 'encoder.layers.0.attentions.1.attention.attention_weights.weight'
    if 'img_backbone.conv1.weight' not in state or gkt not in state:
        heads = sorted({k.split('.')[0] for k in state})
        raise CheckpointError('not a MapTR (GKT encoder) checkpoint: no '
                              f'{"img_backbone.conv1.weight" if gkt in state else gkt!r}; '
                              f'top-level modules {heads}')
    depth = 50 if 'img_backbone.layer1.0.conv3.weight' in state else 18
    layers = len({k.split('.')[4] for k in state if k.startswith(_TF + 'decoder.layers.')})
    vecs = state.get(_HEAD + 'instance_embedding.weight', torch.empty(0)).shape[:1]
    bev = state.get(_HEAD + 'bev_embedding.weight', torch.empty(0)).shape[:1]
    found = {'resnet_depth': depth, 'decoder_layers': layers, 'num_vec': tuple(vecs),
             'bev_cells': tuple(bev)}
    for name in MAPTR_PRESETS:
        config = preset(name)
        expected = {'resnet_depth': config.backbone.depth,
                    'decoder_layers': config.decoder.num_layers,
                    'num_vec': (config.queries.num_instances,),
                    'bev_cells': (config.view_transform.bev_x * config.view_transform.bev_y,)}
        if found == expected:
            return name
    raise CheckpointError(f'MapTR checkpoint of another architecture: {found} matches neither '
                          f'maptr_nano nor maptr_tiny')


def convert_state_dict(state: dict[str, torch.Tensor], config: ModelConfig,
                       source: str = 'MapTR checkpoint') -> tuple[dict[str, torch.Tensor],
                                                                  ImportReport]:
    """Map a MapTR state dict onto the model of ``config`` (fp32), checking every key and shape.

    Raises:
        CheckpointError: naming every MapTR key no rule places, every model key nothing fills,
            and every shape mismatch (key and both shapes).
    """
    own = build_model(config).state_dict()
    out: dict[str, torch.Tensor] = {}
    unplaced, not_needed, mismatched = [], {}, []
    for key, value in state.items():
        if key in _NOT_NEEDED:
            not_needed[key] = _NOT_NEEDED[key]
            continue
        target = map_key(key)
        if target is None or target not in own:
            unplaced.append(key)
            continue
        if target == 'view_transform.level_embeds' and value.dim() == 2 and len(value) > 1:
            not_needed[f'{key}[1:]'] = 'feature levels 1.. (MapTR uses one level)'
            value = value[:1]
        if value.shape != own[target].shape:
            mismatched.append(f'{key} {tuple(value.shape)} -> {target} expects '
                              f'{tuple(own[target].shape)}')
            continue
        out[target] = value.to(own[target].dtype) if value.is_floating_point() else value
    problems = []
    if unplaced:
        problems.append(f'{len(unplaced)} key(s) no rule places: {sorted(unplaced)}')
    if mismatched:
        problems.append(f'{len(mismatched)} shape mismatch(es): {mismatched}')
    missing = sorted(set(own) - set(out) - {_target_of(m) for m in mismatched})
    if missing:
        problems.append(f'{len(missing)} model key(s) nothing fills: {missing}')
    if problems:
        raise CheckpointError(f'{source} does not fit {config.preset}: ' + '; '.join(problems))
    return out, ImportReport(config.preset, len(out), not_needed)


def _target_of(mismatch: str) -> str:
    return mismatch.split(' -> ')[1].split(' ')[0]


def import_maptr(path: str | Path, out: str | Path, preset_name: str | None = None,
                 weights_dtype: str = 'fp32') -> tuple[InsMapper, ImportReport]:
    """Read a MapTR ``.pth``, load it into its preset, write our checkpoint to ``out``.

    Args:
        path: the MapTR checkpoint.
        out: the ``.safetensors`` file to write (only when everything fits).
        preset_name: ``maptr_nano`` or ``maptr_tiny``; None detects it from the shapes.
        weights_dtype: ``fp32`` or ``fp16`` storage.

    Raises:
        CheckpointError: see :func:`read_maptr_checkpoint`, :func:`detect_preset` and
            :func:`convert_state_dict`; also for a preset that is not a MapTR preset.
    """
    state = read_maptr_checkpoint(path)
    detected = detect_preset(state)
    if preset_name is None:
        preset_name = detected
    if preset_name not in MAPTR_PRESETS:
        raise CheckpointError(f'--preset {preset_name!r} is not one of {list(MAPTR_PRESETS)}')
    if preset_name != detected:
        raise CheckpointError(f'{str(path)!r} is a {detected} checkpoint, not {preset_name}')
    try:
        config = preset(preset_name)
    except ConfigError as err:
        raise CheckpointError(str(err)) from err
    tensors, report = convert_state_dict(state, config, repr(str(path)))
    model = build_model(config)
    load_state(model, tensors, str(path))
    save_checkpoint(model.eval(), out, weights_dtype)
    return model, report


def main(argv: list[str] | None = None) -> int:
    """``insmapper import-maptr``: exit 0 on success, 1 with one error line otherwise."""
    parser = argparse.ArgumentParser(
        prog='insmapper import-maptr',
        description="Convert a MapTR checkpoint (hustvl/MapTR's released .pth) into an "
                    'insmapper_ros checkpoint for the node, demo, eval and train --init.')
    parser.add_argument('checkpoint', help='MapTR .pth file (mmcv format)')
    parser.add_argument('--preset', choices=MAPTR_PRESETS, default=None,
                        help='model preset; default: detected from the weights')
    parser.add_argument('--out', required=True, help='output .safetensors file')
    parser.add_argument('--fp16', action='store_true', help='store weights as fp16 (half size)')
    args = parser.parse_args(argv)
    try:
        _, report = import_maptr(args.checkpoint, args.out, args.preset,
                                 'fp16' if args.fp16 else 'fp32')
    except CheckpointError as err:
        print(f'import-maptr: {err}; nothing written', file=sys.stderr)
        return 1
    print(f'import-maptr: {report.mapped} tensors -> {args.out} (preset {report.preset})')
    for key, why in report.not_needed.items():
        print(f'import-maptr: not used: {key} ({why})')
    return 0
