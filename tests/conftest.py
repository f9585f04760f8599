"""Shared test setup: every test runs torch on one thread (as every `bench run` worker does),
which keeps CPU results deterministic and avoids oversubscribing the 2-core CI machine."""

import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
