import warnings

import pytest
import torch

warnings.filterwarnings("ignore", category=FutureWarning)
warnings.filterwarnings("ignore", message="Nested TransformedEnvs")


@pytest.fixture(autouse=True)
def _limit_threads():
    # CI and dev machines have 2 cores; keep each test single-process and deterministic.
    torch.set_num_threads(1)
    yield
