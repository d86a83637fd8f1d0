"""``insmapper import-maptr``: key map, preset detection and one clear error per bad input."""

from __future__ import annotations

import os
import pickle

import pytest
import torch

from insmapper_ros.errors import CheckpointError
from insmapper_ros.model import load_model, preset, read_checkpoint
from insmapper_ros.model.import_maptr import (
    convert_state_dict,
    detect_preset,
    import_maptr,
    main,
    map_key,
)
from tests.model.maptr_helpers import (
    maptr_keys_for,
    nano_maptr_keys,
    random_maptr_state_dict,
    save_mmcv_checkpoint,
)


@pytest.fixture(scope='module')
def nano_state():
    return random_maptr_state_dict(preset('maptr_nano'), nano_maptr_keys())


@pytest.fixture(scope='module')
def tiny_state():
    config = preset('maptr_tiny')
    return random_maptr_state_dict(config, maptr_keys_for(config, nano_maptr_keys()), seed=1)


def test_every_maptr_nano_key_is_placed_or_named(nano_state):
    assert len(nano_state) == 240  # the fixture's real key list
    tensors, report = convert_state_dict(nano_state, preset('maptr_nano'))
    assert report.mapped == len(tensors) == 239
    assert set(report.not_needed) == {'pts_bbox_head.code_weights',
                                      'pts_bbox_head.transformer.level_embeds[1:]'}
    torch.testing.assert_close(tensors['view_transform.level_embeds'],
                               nano_state['pts_bbox_head.transformer.level_embeds'][:1])
    key = 'pts_bbox_head.transformer.encoder.layers.0.attentions.1.attention.value_proj.weight'
    assert map_key(key) == 'view_transform.layers.0.cross_attn.value_proj.weight'
    assert torch.equal(tensors[map_key(key)], nano_state[key])


def test_presets_are_detected_from_shapes(nano_state, tiny_state):
    assert detect_preset(nano_state) == 'maptr_nano'
    assert len(tiny_state) == 590  # MapTR-tiny's state dict size (fixture README)
    assert detect_preset(tiny_state) == 'maptr_tiny'


def test_import_writes_a_checkpoint_the_loaders_take(tiny_state, tmp_path):
    pth = save_mmcv_checkpoint({k: v.half() if v.is_floating_point() else v
                                for k, v in tiny_state.items()}, tmp_path / 'tiny.pth')
    out = tmp_path / 'tiny.safetensors'
    assert main([str(pth), '--preset', 'maptr_tiny', '--out', str(out), '--fp16']) == 0
    checkpoint = read_checkpoint(out, expected_preset='maptr_tiny')
    assert checkpoint.class_names == ('divider', 'ped_crossing', 'boundary')
    model = load_model(out)
    key = 'pts_bbox_head.transformer.decoder.layers.5.attentions.0.attn.in_proj_weight'
    torch.testing.assert_close(model.decoder.layers[5].self_attn.in_proj_weight,
                               tiny_state[key].half().float(), rtol=0, atol=0)
    assert model.decoder.layers[5].self_attn.num_heads == 8


def _refused(tmp_path, pth, capsys, *extra) -> str:
    out = tmp_path / 'out.safetensors'
    assert main([str(pth), '--out', str(out), *extra]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and 'nothing written' in err
    assert not out.exists() and not list(tmp_path.glob('out.safetensors*'))
    return err


def test_truncated_file_is_refused(tmp_path, capsys):
    pth = save_mmcv_checkpoint({'img_backbone.conv1.weight': torch.ones(64, 3, 7, 7)},
                               tmp_path / 'full.pth')
    data = pth.read_bytes()
    pth.write_bytes(data[:len(data) // 2])
    assert 'not a readable torch checkpoint' in _refused(tmp_path, pth, capsys)


class _Payload:
    """Unpickling this would create a file; weights_only must refuse before it runs."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (os.makedirs, (self.path,))


def test_pickled_object_is_refused_without_running_it(tmp_path, capsys):
    marker = tmp_path / 'created_by_pickle'
    pth = tmp_path / 'evil.pth'
    torch.save({'meta': {'hook': _Payload(str(marker))},
                'state_dict': {'img_backbone.conv1.weight': torch.ones(1)}}, pth)
    err = _refused(tmp_path, pth, capsys)
    assert 'pickled Python objects' in err
    assert not marker.exists()
    with open(tmp_path / 'plain.pkl', 'wb') as handle:  # a pickle that is not a torch file
        pickle.dump({'state_dict': {}}, handle)
    assert 'nothing written' in _refused(tmp_path, tmp_path / 'plain.pkl', capsys)


def test_checkpoint_of_another_architecture_is_refused(nano_state, tmp_path, capsys):
    # an LSS / BEVPool MapTR (no GKT cross-attention) and a GKT model of other sizes
    lss = {k: v for k, v in nano_state.items() if '.attentions.1.attention.' not in k}
    pth = save_mmcv_checkpoint(lss, tmp_path / 'lss.pth')
    assert 'not a MapTR (GKT encoder) checkpoint' in _refused(tmp_path, pth, capsys)
    other = dict(nano_state)
    other['pts_bbox_head.instance_embedding.weight'] = torch.zeros(70, 512)
    with pytest.raises(CheckpointError, match='another architecture.*num_vec.*70'):
        detect_preset(other)


def test_missing_and_misshaped_keys_are_named(nano_state, tmp_path, capsys):
    missing = dict(nano_state)
    del missing['pts_bbox_head.transformer.can_bus_mlp.0.weight']
    with pytest.raises(CheckpointError, match=r"nothing fills: \['view_transform\.can_bus_mlp"
                                              r"\.0\.weight'\]"):
        convert_state_dict(missing, preset('maptr_nano'))
    shaped = dict(nano_state)
    shaped['pts_bbox_head.cls_branches.1.6.weight'] = torch.zeros(4, 256)  # a 4-class head
    pth = save_mmcv_checkpoint(shaped, tmp_path / 'shaped.pth')
    err = _refused(tmp_path, pth, capsys)
    assert 'pts_bbox_head.cls_branches.1.6.weight (4, 256) -> cls_heads.1.layers.6.weight ' \
           'expects (3, 256)' in err
    extra = dict(nano_state, **{'pts_bbox_head.transformer.extra.weight': torch.zeros(1)})
    with pytest.raises(CheckpointError, match=r'no rule places.*transformer\.extra\.weight'):
        convert_state_dict(extra, preset('maptr_nano'))


def test_preset_that_does_not_match_is_refused(nano_state, tmp_path, capsys):
    pth = save_mmcv_checkpoint(nano_state, tmp_path / 'nano.pth')
    assert 'is a maptr_nano checkpoint, not maptr_tiny' in _refused(
        tmp_path, pth, capsys, '--preset', 'maptr_tiny')
    with pytest.raises(CheckpointError, match='does not exist'):
        import_maptr(tmp_path / 'absent.pth', tmp_path / 'x.safetensors')
