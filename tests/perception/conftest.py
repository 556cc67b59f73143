import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """The tiny tensors of these tests run faster on one thread than on a shared, busy machine's two."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
