"""Fixtures shared by the lpstrain tests."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture
def one_thread():
    """torch on one thread for the test: tiny models on a busy 2-core machine spend most of a
    step with 2 threads waiting on each other (OpenMP spinning). A module opts in with
    ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
