import pytest

from msg_conversions.types import rclpy_types, rosbags_types


@pytest.fixture(params=['rosbags', 'rclpy'])
def types(request):
    """Each conversion is checked with both message backends."""
    return rosbags_types() if request.param == 'rosbags' else rclpy_types()
