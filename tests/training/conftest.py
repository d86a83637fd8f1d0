"""Fixtures shared by the trainer tests: one torch thread, one tiny rendered bag per module."""

import pytest
import torch
from training_helpers import make_bags


@pytest.fixture
def one_thread():
    """Run the test on one torch thread (restored afterwards)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    """A tiny procedural world (seed 3, three poses) rendered once per test module."""
    return make_bags(tmp_path_factory.mktemp('worlds') / 'w', '3:4', poses=3)[0]
