"""Checkpoint files: safetensors weights plus metadata, loaded without executing any code.

One ``.safetensors`` file holds the state dict and, in its string metadata, the format tag and
version, the resolved config (JSON), the class names, the code revision (``git rev-parse HEAD``
or ``unknown``) and the stored weight dtype. Weights may be stored as fp16 to ship a small file;
floating-point tensors are cast back to the model's dtype on load. A pickle (``torch.save``) file
is refused before anything in it is interpreted: safetensors parses only a JSON header and raw
tensor bytes.
"""

from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from insmapper_ros.errors import CheckpointError, ConfigError
from insmapper_ros.map_element import CLASS_NAMES
from insmapper_ros.model.config import ModelConfig, config_from_dict, config_to_dict
from insmapper_ros.model.insmapper import InsMapper, build_model
from insmapper_ros.model.state_dict import check_state_dict

FORMAT_NAME = 'insmapper_ros.checkpoint'
FORMAT_VERSION = 1
_DTYPES = {'fp32': torch.float32, 'fp16': torch.float16}


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint's contents after validation of its metadata.

    Attributes:
        config: the resolved model config.
        state_dict: name -> tensor, as stored (possibly fp16).
        class_names: class names in id order.
        code_revision: git revision of the code that wrote it, or ``unknown``.
        format_version: the file format version.
        weights_dtype: ``fp32`` or ``fp16``, the stored dtype of floating-point tensors.
    """

    config: ModelConfig
    state_dict: dict[str, torch.Tensor]
    class_names: tuple[str, ...]
    code_revision: str
    format_version: int
    weights_dtype: str


def code_revision() -> str:
    """``git rev-parse HEAD`` of the source tree, or ``unknown``."""
    try:
        result = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=Path(__file__).parent,
                                capture_output=True, text=True, timeout=5, check=True)
    except (OSError, subprocess.SubprocessError):
        return 'unknown'
    return result.stdout.strip() or 'unknown'


def save_checkpoint(model: InsMapper, path: str | Path, weights_dtype: str = 'fp32') -> None:
    """Write ``model`` (weights, config, class names, revision) to a safetensors file.

    Args:
        model: the network.
        path: target file, conventionally ``*.safetensors``.
        weights_dtype: ``fp32`` or ``fp16`` storage of floating-point tensors.

    Raises:
        CheckpointError: for an unknown ``weights_dtype``.
    """
    if weights_dtype not in _DTYPES:
        raise CheckpointError(f'weights_dtype = {weights_dtype!r} is not one of {list(_DTYPES)}')
    dtype = _DTYPES[weights_dtype]
    tensors = {}
    for name, tensor in model.state_dict().items():
        tensor = tensor.detach().cpu()
        if tensor.is_floating_point():
            tensor = tensor.to(dtype)
        tensors[name] = tensor.contiguous().clone()
    metadata = {
        'format': FORMAT_NAME,
        'format_version': str(FORMAT_VERSION),
        'config': json.dumps(config_to_dict(model.config)),
        'class_names': json.dumps(list(CLASS_NAMES[:model.config.num_classes])),
        'code_revision': code_revision(),
        'weights_dtype': weights_dtype,
    }
    # Written next to the target and renamed: a run stopped mid-write never leaves a torn file
    # under the final name.
    path = Path(path)
    partial = path.with_name(path.name + '.partial')
    save_file(tensors, str(partial), metadata=metadata)
    partial.replace(path)


def _read_metadata(path: Path) -> dict[str, str]:
    try:
        with safe_open(str(path), framework='pt') as handle:
            return handle.metadata() or {}
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f'{str(path)!r} is not a readable safetensors checkpoint '
                              f'(truncated, foreign or a pickle file, which is refused): '
                              f'{err}') from err


def read_checkpoint(path: str | Path, expected_preset: str | None = None) -> Checkpoint:
    """Read and validate a checkpoint's metadata and tensors (no model is built).

    Args:
        path: the file.
        expected_preset: when given, the stored config's ``preset`` must equal it.

    Raises:
        CheckpointError: missing file, not safetensors (e.g. a pickle), truncated, foreign
            metadata, unsupported version, invalid config, other class names, another preset.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f'checkpoint {str(path)!r} does not exist')
    meta = _read_metadata(path)
    if meta.get('format') != FORMAT_NAME:
        raise CheckpointError(f'{str(path)!r} is not an insmapper_ros checkpoint '
                              f'(metadata format = {meta.get("format")!r})')
    for key in ('format_version', 'config', 'class_names', 'code_revision', 'weights_dtype'):
        if key not in meta:
            raise CheckpointError(f'{str(path)!r}: metadata field {key!r} is missing')
    if meta['format_version'] != str(FORMAT_VERSION):
        raise CheckpointError(f'{str(path)!r}: format version {meta["format_version"]!r} is '
                              f'not supported (this code reads {FORMAT_VERSION})')
    try:
        config = config_from_dict(json.loads(meta['config']))
        class_names = tuple(json.loads(meta['class_names']))
    except (ConfigError, json.JSONDecodeError, TypeError) as err:
        raise CheckpointError(f'{str(path)!r}: invalid stored config: {err}') from err
    if class_names != CLASS_NAMES[:config.num_classes]:
        raise CheckpointError(f'{str(path)!r}: class names {list(class_names)} differ from '
                              f'{list(CLASS_NAMES[:config.num_classes])}')
    if expected_preset is not None and config.preset != expected_preset:
        raise CheckpointError(f'{str(path)!r} holds preset {config.preset!r}, '
                              f'expected {expected_preset!r}')
    if meta['weights_dtype'] not in _DTYPES:
        raise CheckpointError(f'{str(path)!r}: weights_dtype {meta["weights_dtype"]!r} unknown')
    try:
        state_dict = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f'{str(path)!r}: cannot read tensors (truncated?): {err}') from err
    return Checkpoint(config=config, state_dict=state_dict, class_names=class_names,
                      code_revision=meta['code_revision'],
                      format_version=int(meta['format_version']),
                      weights_dtype=meta['weights_dtype'])


def load_state(model: InsMapper, state_dict: dict[str, torch.Tensor], source: str = '') -> None:
    """Load tensors into ``model`` strictly, casting floats to the model's dtype.

    Raises:
        CheckpointError: naming missing and unexpected keys, or the first shape mismatch.
    """
    own = model.state_dict()
    check_state_dict(own, state_dict, source)
    cast = {}
    for key, value in state_dict.items():
        cast[key] = value.to(own[key].dtype) if value.is_floating_point() else value
    model.load_state_dict(cast, strict=True)


def load_model(path: str | Path, expected_preset: str | None = None) -> InsMapper:
    """Build the model from a checkpoint's config and load its weights (fp32, CPU, eval mode).

    Raises:
        CheckpointError: see :func:`read_checkpoint` and :func:`load_state`.
    """
    checkpoint = read_checkpoint(path, expected_preset)
    try:
        model = build_model(checkpoint.config)
    except ConfigError as err:
        raise CheckpointError(f'{str(path)!r}: stored config cannot be built: {err}') from err
    load_state(model, checkpoint.state_dict, str(path))
    return model.eval()
