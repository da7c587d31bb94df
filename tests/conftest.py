import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True)
def _fixed_numerics():
    """Every test starts from the same numerics: float64 default, fixed seeds, one intra-op thread.

    Why one thread: the solver's tensors are small, and OpenMP worker threads that wait on a busy core
    cost milliseconds per operation.
    """
    torch.set_default_dtype(torch.float64)
    torch.manual_seed(0)
    np.random.seed(0)
    torch.set_num_threads(1)
    yield
