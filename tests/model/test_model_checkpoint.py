import json
import pickle
import zipfile

import pytest
import torch
from model_helpers import random_images, ring_rig, tiny_config
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from insmapper_ros.errors import CheckpointError
from insmapper_ros.model.checkpoint import (
    FORMAT_VERSION,
    load_model,
    read_checkpoint,
    save_checkpoint,
)
from insmapper_ros.model.insmapper import build_model
from insmapper_ros.model.preprocess import preprocess_frame


@pytest.fixture(scope='module')
def model():
    torch.manual_seed(0)
    return build_model(tiny_config()).eval()


@pytest.fixture(scope='module')
def inputs():
    config = tiny_config()
    ks, ts = ring_rig(6)
    images, projections = preprocess_frame(random_images(6), ks, ts, config.input)
    return images[None], projections[None]


@pytest.fixture()
def saved(model, tmp_path):
    path = tmp_path / 'model.safetensors'
    save_checkpoint(model, path)
    return path


def _rewrite(src, dst, edit_tensors=None, edit_meta=None):
    with safe_open(str(src), framework='pt') as handle:
        meta = dict(handle.metadata())
    tensors = load_file(str(src))
    if edit_tensors:
        edit_tensors(tensors)
    if edit_meta:
        edit_meta(meta)
    save_file(tensors, str(dst), metadata=meta)
    return dst


def test_save_load_reproduces_outputs_exactly(model, inputs, saved):
    loaded = load_model(saved)
    assert loaded.config == model.config
    assert not loaded.training
    with torch.no_grad():
        a, b = model(*inputs), loaded(*inputs)
    torch.testing.assert_close(a.pred_logits, b.pred_logits, rtol=0, atol=0)
    torch.testing.assert_close(a.pred_points, b.pred_points, rtol=0, atol=0)


def test_metadata_fields(saved):
    checkpoint = read_checkpoint(saved)
    assert checkpoint.format_version == FORMAT_VERSION
    assert checkpoint.class_names == ('divider', 'ped_crossing', 'boundary', 'centerline')
    assert checkpoint.code_revision == 'unknown' or len(checkpoint.code_revision) == 40
    assert checkpoint.weights_dtype == 'fp32'


def test_fp16_weights_load_back_to_fp32(model, inputs, tmp_path, saved):
    path = tmp_path / 'half.safetensors'
    save_checkpoint(model, path, weights_dtype='fp16')
    assert path.stat().st_size < 0.6 * saved.stat().st_size
    checkpoint = read_checkpoint(path)
    assert checkpoint.weights_dtype == 'fp16'
    assert checkpoint.state_dict['reference_points.weight'].dtype == torch.float16
    loaded = load_model(path)
    assert all(p.dtype == torch.float32 for p in loaded.parameters())
    with torch.no_grad():
        a, b = model(*inputs), loaded(*inputs)
    torch.testing.assert_close(a.pred_points, b.pred_points, rtol=0, atol=5e-3)
    # integer buffers keep their dtype
    key = next(k for k in checkpoint.state_dict if k.endswith('num_batches_tracked'))
    assert checkpoint.state_dict[key].dtype == torch.int64


def test_missing_file(tmp_path):
    with pytest.raises(CheckpointError, match='does not exist'):
        read_checkpoint(tmp_path / 'nope.safetensors')


def test_missing_keys_are_named(saved, tmp_path):
    path = _rewrite(saved, tmp_path / 'missing.safetensors',
                    edit_tensors=lambda t: t.pop('reference_points.bias'))
    with pytest.raises(CheckpointError, match=r"missing keys \['reference_points.bias'\]"):
        load_model(path)


def test_unexpected_keys_are_named(saved, tmp_path):
    path = _rewrite(saved, tmp_path / 'extra.safetensors',
                    edit_tensors=lambda t: t.update({'head.extra': torch.zeros(2)}))
    with pytest.raises(CheckpointError, match=r"unexpected keys \['head.extra'\]"):
        load_model(path)


def test_shape_mismatch_is_named(saved, tmp_path):
    def shrink(tensors):
        tensors['reference_points.weight'] = tensors['reference_points.weight'][:, :5].clone()
    path = _rewrite(saved, tmp_path / 'shape.safetensors', edit_tensors=shrink)
    with pytest.raises(CheckpointError, match=r"'reference_points.weight' has shape \(2, 5\)"):
        load_model(path)


def test_other_preset_is_refused(saved):
    with pytest.raises(CheckpointError, match="preset 'tiny_test', expected 'small'"):
        read_checkpoint(saved, expected_preset='small')
    assert read_checkpoint(saved, expected_preset='tiny_test').config.preset == 'tiny_test'


def test_wrong_version_class_names_and_config(saved, tmp_path):
    cases = {
        'version': (lambda m: m.update(format_version='99'), 'format version'),
        'classes': (lambda m: m.update(class_names=json.dumps(['a', 'b', 'c', 'd'])),
                    'class names'),
        'config': (lambda m: m.update(config=json.dumps({'decoder': {'layers': 3}})),
                   "unknown config key 'decoder.layers'"),
        'field': (lambda m: m.pop('code_revision'), "'code_revision' is missing"),
    }
    for name, (edit, message) in cases.items():
        path = _rewrite(saved, tmp_path / f'{name}.safetensors', edit_meta=edit)
        with pytest.raises(CheckpointError, match=message):
            read_checkpoint(path)


def test_foreign_safetensors_file(tmp_path):
    path = tmp_path / 'foreign.safetensors'
    save_file({'weight': torch.zeros(3)}, str(path))
    with pytest.raises(CheckpointError, match='not an insmapper_ros checkpoint'):
        read_checkpoint(path)


@pytest.mark.parametrize('keep', [0.5, 0.9, 20 / 1e9])
def test_truncated_file(saved, tmp_path, keep):
    data = saved.read_bytes()
    path = tmp_path / 'cut.safetensors'
    path.write_bytes(data[:max(4, int(len(data) * keep))])
    with pytest.raises(CheckpointError):
        read_checkpoint(path)


def test_random_bytes_and_empty_file(tmp_path):
    path = tmp_path / 'noise.safetensors'
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(CheckpointError):
        read_checkpoint(path)
    path.write_bytes(b'')
    with pytest.raises(CheckpointError):
        read_checkpoint(path)


class _Payload:
    """Unpickling this calls Path.touch(marker): proof that code ran."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import pathlib
        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def test_crafted_pickle_is_refused_and_does_not_run(tmp_path):
    marker = tmp_path / 'code_ran'
    raw = tmp_path / 'raw_pickle.safetensors'
    raw.write_bytes(pickle.dumps({'state_dict': _Payload(str(marker))}, protocol=4))
    torch_zip = tmp_path / 'torch_save.safetensors'
    with zipfile.ZipFile(torch_zip, 'w') as zf:  # the layout of a torch.save file
        zf.writestr('archive/data.pkl', raw.read_bytes())
        zf.writestr('archive/version', '3\n')
    # sanity: this payload really would run when unpickled
    probe = tmp_path / 'probe'
    pickle.loads(pickle.dumps(_Payload(str(probe))))
    assert probe.exists()
    for path in (raw, torch_zip):
        with pytest.raises(CheckpointError, match='pickle file, which is refused'):
            load_model(path)
    assert not marker.exists()


def test_unknown_weights_dtype_on_save(model, tmp_path):
    with pytest.raises(CheckpointError, match='bf8'):
        save_checkpoint(model, tmp_path / 'x.safetensors', weights_dtype='bf8')
