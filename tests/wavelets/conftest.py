"""Shared setup of the wavelet tests."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _single_thread():
    """Run on one intra-op thread: these tests use tiny tensors, and on a shared 2-core machine two OpenMP threads
    make every small conv wait for a descheduled sibling (~30 ms per conv measured under load, vs ~0.05 ms)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
