"""Shared test fixtures."""

import pytest
import torch as th


@pytest.fixture
def one_torch_thread():
    """Tiny networks run faster on one thread, and the test machine is shared."""
    previous = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(previous)
