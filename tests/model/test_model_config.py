import pytest
import yaml

from insmapper_ros.errors import ConfigError
from insmapper_ros.model.config import (
    PRESETS,
    ModelConfig,
    config_from_dict,
    config_to_dict,
    load_config,
    preset,
    save_config,
)


@pytest.mark.parametrize('name', sorted(PRESETS))
def test_yaml_round_trip(name, tmp_path):
    path = tmp_path / f'{name}.yaml'
    save_config(preset(name), path)
    loaded = load_config(path)
    assert loaded == preset(name)
    assert isinstance(loaded.view_transform.pillar_heights_m, tuple)


def test_paper_preset_is_the_paper_setting():
    c = preset('paper_r50')
    assert (c.input.num_cameras, c.input.height, c.input.width) == (6, 480, 800)
    assert c.backbone.depth == 50 and c.backbone.frozen_stages == 1 and c.backbone.norm_eval
    assert (c.view_transform.bev_x, c.view_transform.bev_y) == (200, 100)
    assert c.view_transform.pillar_heights_m == (-1.5, -0.5, 0.5, 1.5)
    assert (c.view_transform.kernel_rows, c.view_transform.kernel_cols) == (3, 5)
    assert c.decoder.num_layers == 6 and c.decoder.num_heads == 8 and c.decoder.num_points == 4
    assert (c.queries.num_instances, c.queries.num_points) == (50, 20)
    assert c.num_classes == 4 and c.embed_dims == 256 and c.ffn_dims == 512
    assert (c.queries.scheme, c.queries.fusion) == ('hybrid', 'attention')
    assert c.decoder.aggregation == 'inner' and c.decoder.aggregation_position == 'after_cross'


def test_small_preset_keeps_the_insmapper_modules():
    c = preset('small')
    assert c.backbone.depth == 18
    assert (c.queries.scheme, c.queries.fusion, c.decoder.aggregation) == (
        'hybrid', 'attention', 'inner')


def test_partial_yaml_takes_defaults(tmp_path):
    path = tmp_path / 'partial.yaml'
    path.write_text('decoder:\n  num_layers: 2\n  aggregation: vanilla\n')
    config = load_config(path)
    assert config.decoder.num_layers == 2 and config.decoder.aggregation == 'vanilla'
    assert config.queries == ModelConfig().queries


@pytest.mark.parametrize('data, key', [
    ({'decoderr': {}}, "'decoderr'"),
    ({'decoder': {'num_layer': 2}}, "'decoder.num_layer'"),
    ({'view_transform': {'bev_z': 3}}, "'view_transform.bev_z'"),
])
def test_unknown_keys_are_rejected_by_name(data, key):
    with pytest.raises(ConfigError, match=key):
        config_from_dict(data)


@pytest.mark.parametrize('data, message', [
    ({'queries': {'scheme': 'grid'}}, "queries.scheme = 'grid'"),
    ({'queries': {'fusion': 'max'}}, "queries.fusion = 'max'"),
    ({'decoder': {'aggregation': 'global'}}, "decoder.aggregation = 'global'"),
    ({'decoder': {'aggregation_position': 'last'}}, "aggregation_position = 'last'"),
    ({'decoder': {'blocking_epsilon': 1.5}}, 'blocking_epsilon = 1.5'),
    ({'decoder': {'num_layers': 'six'}}, 'decoder.num_layers must be int'),
    ({'backbone': {'depth': 19}}, 'backbone.depth = 19'),
    ({'view_transform': {'kernel_cols': 4}}, 'kernel_cols = 4'),
    ({'embed_dims': 100}, 'divisible'),
    ({'decoder': []}, 'decoder must be a mapping'),
])
def test_bad_values_are_rejected(data, message):
    with pytest.raises(ConfigError, match=message):
        config_from_dict(data)


def test_unknown_preset_lists_known():
    with pytest.raises(ConfigError, match='paper_r50'):
        preset('huge')


def test_unreadable_yaml(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('decoder: [unclosed\n')
    with pytest.raises(ConfigError, match='cannot read'):
        load_config(path)
    with pytest.raises(ConfigError, match='cannot read'):
        load_config(tmp_path / 'missing.yaml')


def test_dict_is_plain_yaml():
    text = yaml.safe_dump(config_to_dict(preset('paper_r50')))
    assert 'pillar_heights_m' in text and '!!python' not in text
