"""Model tests run single-threaded: the machine is shared and 2 intra-op threads on a loaded
2-core CPU spin against each other (measured several times slower, see docs/model.md)."""

import pytest
import torch


@pytest.fixture(autouse=True, scope='module')
def _single_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
