"""Fixtures of the node tests; their helpers live in node_harness.py and node_bags.py."""

import os
import random

import pytest


@pytest.fixture
def ros_env():
    """Environment of a test's ROS processes: their own domain, localhost only, one thread."""
    return dict(os.environ, ROS_DOMAIN_ID=str(random.randint(1, 99)),
                ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', OMP_NUM_THREADS='1',
                PYTHONUNBUFFERED='1')


@pytest.fixture
def harness_params():
    """Parameters of the ``harness`` node; a test module overrides this fixture to change them."""
    return {}


@pytest.fixture
def harness(harness_params):
    """A calibrated in-process node with a fake predictor (``node_harness.Harness``)."""
    from node_harness import FakePredictor, Harness  # needs rclpy: imported on use only

    with Harness(FakePredictor(), params=harness_params) as h:
        h.setup_calibration()
        yield h


@pytest.fixture
def decoded(monkeypatch):
    """The messages the frame assembler decodes (``image_msg_to_rgb``), in call order, from
    any thread."""
    import insmapper_ros.online.frame as frame_module

    calls = []
    real = frame_module.image_msg_to_rgb

    def counting(msg, max_pixels, min_size=None):
        calls.append(msg)
        return real(msg, max_pixels, min_size)

    monkeypatch.setattr(frame_module, 'image_msg_to_rgb', counting)
    return calls
