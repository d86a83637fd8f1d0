"""Shared pieces of the MapTR tests: the reference fixture and MapTR-format state dicts."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from insmapper_ros.model import build_model
from insmapper_ros.model.config import ModelConfig
from insmapper_ros.model.import_maptr import map_key

FIXTURE = Path(os.environ.get(
    'INSMAPPER_MAPTR_FIXTURE',
    Path(__file__).resolve().parents[2].parent / 'shared' / 'fixtures' / 'maptr_nano'))


def fixture_dir() -> Path:
    """The MapTR-nano reference fixture folder; skips the test when it is not there."""
    if not (FIXTURE / 'weights.safetensors').is_file():
        pytest.skip(f'MapTR reference fixture not found at {FIXTURE} '
                    '(set INSMAPPER_MAPTR_FIXTURE)')
    return FIXTURE


def load_case(case: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray]:
    """(inputs, MapTR's outputs, img (1, N, 3, Hp, Wp) float32) of ``case_<case>``.

    The image tensor is built exactly as the fixture README defines it: float32
    ``(u8 - mean) / std``, zero padding at the bottom and right.
    """
    folder = fixture_dir()
    inputs = dict(np.load(folder / f'case_{case}.npz'))
    outputs = dict(np.load(folder / f'outputs_case_{case}.npz'))
    return inputs, outputs, maptr_image_tensor(inputs['img_u8'], inputs)


def maptr_image_tensor(u8: np.ndarray, inputs: dict[str, np.ndarray]) -> np.ndarray:
    """MapTR's ``img`` (1, N, 3, Hp, Wp) float32 from (N, h, w, 3) uint8 RGB images.

    As the fixture READMEs define it: float32 ``(u8 - mean) / std`` with the case's
    ``img_norm_mean`` / ``img_norm_std``, zero padding at the bottom and right up to
    ``img_shape``.
    """
    h, w = u8.shape[1:3]
    hp, wp = (int(v) for v in inputs['img_shape'][0][:2])
    norm = (u8.astype(np.float32) - inputs['img_norm_mean']) / inputs['img_norm_std']
    img = np.zeros((1, len(u8), 3, hp, wp), np.float32)
    img[0, :, :, :h, :w] = norm.transpose(0, 3, 1, 2)
    return img


def nano_maptr_keys() -> list[str]:
    """The 240 keys of the fixture's MapTR-nano state dict (``state_dict_keys.txt``)."""
    lines = (fixture_dir() / 'state_dict_keys.txt').read_text().splitlines()
    return [line.split('\t')[0] for line in lines if line.strip()]


def maptr_keys_for(config: ModelConfig, nano_keys: list[str]) -> list[str]:
    """MapTR's key list for another decoder depth / backbone, derived from the nano keys."""
    keys = ['img_backbone.' + k for k in build_model(config).backbone.state_dict()]
    for key in nano_keys:
        if key.startswith('img_backbone.'):
            continue
        for marker in ('decoder.layers.0.', 'cls_branches.0.', 'reg_branches.0.'):
            if marker in key:
                keys += [key.replace(marker, marker.replace('.0.', f'.{i}.'))
                         for i in range(config.decoder.num_layers)]
                break
        else:
            if not any(f'{m}{i}.' in key for m in ('decoder.layers.', 'cls_branches.',
                                                   'reg_branches.') for i in range(1, 9)):
                keys.append(key)
    return keys


def random_maptr_state_dict(config: ModelConfig, keys: list[str],
                            seed: int = 0) -> dict[str, torch.Tensor]:
    """A MapTR-format state dict for ``config`` with random values (shapes from our model)."""
    own = build_model(config).state_dict()
    generator = torch.Generator().manual_seed(seed)
    out = {}
    for key in keys:
        if key.endswith('code_weights'):
            out[key] = torch.ones(4)
            continue
        target = own[map_key(key)]
        shape = (4, target.shape[1]) if key.endswith('level_embeds') else target.shape
        if not target.is_floating_point():
            out[key] = torch.zeros(shape, dtype=target.dtype)
        elif key.endswith('running_var'):
            out[key] = 0.5 + torch.rand(shape, generator=generator)
        else:
            out[key] = 0.05 * torch.randn(shape, generator=generator)
    return out


def save_mmcv_checkpoint(state: dict[str, torch.Tensor], path: Path) -> Path:
    """Write ``state`` the way mmcv's ``save_checkpoint`` does (meta, state_dict, optimizer)."""
    meta = {'mmcv_version': '1.4.0', 'CLASSES': ('divider', 'ped_crossing', 'boundary'),
            'epoch': 110, 'iter': 1, 'config': "model = dict(type='MapTR')"}
    torch.save({'meta': meta, 'state_dict': state, 'optimizer': {'state': {}, 'param_groups': []}},
               path)
    return path


def imported_maptr_nano(path: Path | None = None):
    """The fixture's MapTR-nano weights imported into ``maptr_nano`` (eval mode), as
    ``insmapper import-maptr`` does; written as our checkpoint to ``path`` when given."""
    from safetensors.torch import load_file

    from insmapper_ros.model import preset
    from insmapper_ros.model.checkpoint import load_state, save_checkpoint
    from insmapper_ros.model.import_maptr import convert_state_dict

    config = preset('maptr_nano')
    tensors, _ = convert_state_dict(load_file(str(fixture_dir() / 'weights.safetensors')), config)
    model = build_model(config)
    load_state(model, tensors)
    model.eval()
    if path is not None:
        save_checkpoint(model, path)
    return model


def max_diff(ours: torch.Tensor, theirs: np.ndarray) -> float:
    """Largest absolute difference, in float64, between our tensor and MapTR's array."""
    return float(np.abs(ours.numpy().astype(np.float64) - theirs.astype(np.float64)).max())


def _maptr_instances(outputs: dict[str, np.ndarray]) -> np.ndarray:
    """The query each of MapTR's results comes from (nearest de-normalised line)."""
    last = outputs['last_pts_preds'][0].astype(np.float64) * [30.0, 60.0] - [15.0, 30.0]
    dist = np.abs(last[None] - outputs['result_pts_3d'][:, None].astype(np.float64))
    return dist.max((2, 3)).argmin(1)


def assert_selections_match(pred, outputs: dict[str, np.ndarray], score_tol: float,
                            point_m_tol: float) -> None:
    """Our post-processed predictions select the same 50 (query, class) pairs as MapTR's
    ``get_bboxes`` in ``outputs``, with scores within ``score_tol`` and points and boxes
    within ``point_m_tol`` metres (the order among near-equal scores may differ)."""
    theirs = {(int(q), int(k)): j for j, (q, k) in
              enumerate(zip(_maptr_instances(outputs), outputs['result_labels_3d'],
                            strict=True))}
    ours = {(int(q), int(k)): j for j, (q, k) in
            enumerate(zip(pred.instance, pred.labels_3d, strict=True))}
    assert len(ours) == 50 and set(ours) == set(theirs)
    mine = [ours[key] for key in theirs]
    order = list(theirs.values())
    assert max_diff(pred.scores_3d[mine], outputs['result_scores_3d'][order]) < score_tol
    assert max_diff(pred.pts_3d[mine], outputs['result_pts_3d'][order]) < point_m_tol
    assert max_diff(pred.boxes_3d[mine], outputs['result_boxes_3d'][order]) < point_m_tol
