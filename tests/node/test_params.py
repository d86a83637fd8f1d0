from pathlib import Path

import pytest
import yaml

from insmapper_ros.errors import ConfigError
from insmapper_ros.node.params import PARAMETERS, SPECS, NodeParams, typed_value, validate

SHIPPED = Path(__file__).resolve().parents[2] / 'insmapper_ros' / 'config' / 'insmapper_node.yaml'


def flatten(tree, prefix=''):
    out = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def test_every_parameter_has_a_description_and_valid_default():
    for spec in PARAMETERS:
        assert spec.description.strip(), spec.name
        assert validate({spec.name: spec.default}, running=False) is None, spec.name


def test_shipped_yaml_declares_exactly_the_parameters_with_valid_values():
    data = yaml.safe_load(SHIPPED.read_text())
    values = flatten(data['/**']['ros__parameters'])
    assert set(values) == set(SPECS)
    params = NodeParams.from_values(values)
    assert params.cameras[0] == 'cam_front'
    assert params.image_topic('cam_back') == '/cameras/cam_back/image_rect/compressed'
    assert params.camera_info_topic('cam_back') == '/cameras/cam_back/camera_info'
    assert params.input_reduced_decode is True


@pytest.mark.parametrize('name, value, fragment', [
    ('image_transport', 'theora', 'image_transport'),
    ('image_topic_format', '/cameras/front', '{camera}'),
    ('calibration.source', 'lidar', 'calibration.source'),
    ('model.device', 'tpu', 'model.device'),
    ('model.precision', 'int8', 'model.precision'),
    ('sync.slop_s', -0.1, 'sync.slop_s'),
    ('sync.slop_s', float('nan'), 'sync.slop_s'),
    ('output.score_threshold', 1.5, 'score_threshold'),
    ('output.max_elements', 0, 'max_elements'),
    ('output.max_elements', 2.5, 'max_elements must be int'),
    ('output.markers', 'yes', 'output.markers must be bool'),
    ('input.reduced_decode', 1, 'input.reduced_decode must be bool'),
    ('input.reduced_decode', 'false', 'input.reduced_decode must be bool'),
    ('cameras', ['a', 'a'], 'unique'),
    ('cameras', [], 'non-empty'),
    ('diagnostics.period_s', 0.0, 'period_s'),
    ('model.typo', 1, 'unknown parameter'),
])
def test_invalid_values_are_refused_with_a_reason(name, value, fragment):
    reason = validate({name: value}, running=False)
    assert reason is not None and fragment in reason
    with pytest.raises(ConfigError, match=fragment.replace('{', r'\{').replace('}', r'\}')):
        NodeParams.from_values({name: value})


def test_only_output_parameters_change_while_running():
    assert validate({'output.score_threshold': 0.5}, running=True) is None
    assert validate({'output.markers': False}, running=True) is None
    reason = validate({'model.device': 'cpu'}, running=True)
    assert 'read-only' in reason and 'model.device' in reason
    assert validate({'use_sim_time': True}, running=True) is None


def test_int_accepted_for_float_and_raw_transport_topic():
    params = NodeParams.from_values({'sync.slop_s': 0, 'image_transport': 'raw'})
    assert params.sync_slop_s == 0.0 and isinstance(params.sync_slop_s, float)
    assert params.image_topic('cam_front') == '/cameras/cam_front/image_rect'
    floats = [spec.name for spec in PARAMETERS if isinstance(spec.default, float)]
    assert 'output.score_threshold' in floats
    ints = {name: 1 for name in floats if name not in ('sync.slop_s', 'sync.max_lead_s')}
    params = NodeParams.from_values(ints)
    for name in ints:
        value = getattr(params, name.replace('.', '_'))
        assert value == 1.0 and isinstance(value, float), name
    assert type(typed_value('output.max_elements', 3)) is int
    assert typed_value('output.markers', True) is True


def test_file_calibration_needs_a_file():
    with pytest.raises(ConfigError, match='calibration.file'):
        NodeParams.from_values({'calibration.source': 'file'})


def test_model_threads_is_validated():
    from insmapper_ros.node.params import NodeParams, validate

    assert NodeParams.from_values({'model.threads': 2}).model_threads == 2
    assert NodeParams.from_values({}).model_threads == 0
    assert 'model.threads' in validate({'model.threads': -1}, running=False)
