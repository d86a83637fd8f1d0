from pathlib import Path

import numpy as np
import pytest

from insmapper_ros.node.errors import NodeStartError
from insmapper_ros.node.model_loader import bundled_checkpoint, load_predictor

TINY_MODEL = Path(__file__).with_name('tiny_model.yaml')


def test_fresh_weights_from_a_config_file_predict_and_say_so():
    import torch
    torch.set_num_threads(1)
    loaded = load_predictor('', str(TINY_MODEL), 'cpu', 'fp32')
    if bundled_checkpoint(str(TINY_MODEL)) is None:
        assert 'FRESH WEIGHTS' in loaded.description
    assert loaded.device == 'cpu'
    k = np.array([[30.0, 0, 24], [0, 30.0, 16], [0, 0, 1]])
    ext = np.array([[0, 0, 1, 1.5], [-1, 0, 0, 0], [0, -1, 0, 1.6], [0, 0, 0, 1.0]])
    images = [np.zeros((32, 48, 3), np.uint8)] * 2
    elements = loaded.predictor.predict(images, [k, k], [ext, ext], 0.0, 3)
    assert len(elements) == 3


@pytest.mark.parametrize('checkpoint, preset, device, precision, fragment', [
    ('/nonexistent/model.safetensors', 'small', 'cpu', 'fp32', '/nonexistent/model.safetensors'),
    ('', 'no_such_preset', 'cpu', 'fp32', 'no_such_preset'),
    ('', 'small', 'cpu', 'fp16', 'fp16'),
])
def test_load_failures_are_one_clear_error(tmp_path, checkpoint, preset, device, precision,
                                          fragment):
    with pytest.raises(NodeStartError, match=fragment):
        load_predictor(checkpoint, preset, device, precision)


def test_truncated_checkpoint_is_refused(tmp_path):
    bad = tmp_path / 'bad.safetensors'
    bad.write_bytes(b'\x00\x01 not a checkpoint')
    with pytest.raises(NodeStartError, match='cannot load the model'):
        load_predictor(str(bad), 'small', 'cpu', 'fp32')


def test_the_bundled_checkpoint_belongs_to_its_preset_only():
    from insmapper_ros.model.checkpoint import read_checkpoint
    shipped = bundled_checkpoint('small_lite')
    assert shipped is not None and shipped.name == 'insmapper_small_lite.safetensors'
    assert read_checkpoint(shipped).config.preset == 'small_lite'
    # 'small' is a substring of the file name, but that checkpoint cannot load into 'small'
    assert bundled_checkpoint('small') is None
    assert bundled_checkpoint('/some/where/small_lite.yaml') == shipped
