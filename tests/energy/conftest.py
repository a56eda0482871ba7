"""Fixtures of the energy-model tests."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture
def one_thread():
    """One torch thread for a test, restored after: the tiny model's batches are too small to gain
    from a second thread, and when the other core is busy two threads are several times slower."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
