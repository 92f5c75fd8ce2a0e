import pytest
import torch


@pytest.fixture(scope="module")
def one_torch_thread():
    """Small GP algebra on 2 shared, busy cores: one intra-op thread is ~1000x faster per op than
    two spinning ones (measured: 10x10 Cholesky 7.6 ms vs 6 us). Restored afterwards."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
