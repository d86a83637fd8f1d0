"""MessageTypes.make: the type name is positional-only, so any field name is a keyword."""

import pytest

from msg_conversions import ConversionError
from msg_conversions.types import rclpy_types, rosbags_types


@pytest.mark.parametrize('backend', ['rosbags', 'rclpy'])
def test_a_field_called_name_is_a_keyword_like_any_other(backend):
    types = rosbags_types() if backend == 'rosbags' else rclpy_types()
    status = types.make('diagnostic_msgs/msg/DiagnosticStatus', name='insmapper_node: camera',
                        message='ok', hardware_id='cpu')
    assert (status.name, status.message, status.hardware_id) == (
        'insmapper_node: camera', 'ok', 'cpu')
    assert list(status.values) == []  # the fields not given keep their defaults


def test_an_unknown_field_is_named():
    with pytest.raises(ConversionError, match=r"DiagnosticStatus has no fields \['nmae'\]"):
        rosbags_types().make('diagnostic_msgs/msg/DiagnosticStatus', nmae='x')
