import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))  # for tests/oracles.py


@pytest.fixture(autouse=True)
def _fixed_numerics():
    """Every test starts from the same numerics: float64 default, fixed seeds, two threads."""
    torch.set_default_dtype(torch.float64)
    torch.manual_seed(0)
    np.random.seed(0)
    torch.set_num_threads(2)
    yield
