"""Fixtures shared by the test packages."""

import pytest


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a module's tests, restored afterwards.

    The models under test are small: they gain little from a second thread, and on a shared 2-core
    machine a busy neighbour made 2-thread torch 6-40x slower than one thread (measured: 0.24-1.4 s vs
    0.038 s per training step; docs/learning.md, Threads). One thread keeps the test time predictable.
    """
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
