# Import the package first so its headless MuJoCo default (MUJOCO_GL=egl without a
# display) is in place before any test module imports mujoco.
import viper_sim  # noqa: F401

import pytest


@pytest.fixture
def one_torch_thread():
    """Torch on one thread: the machine's 2 cores are shared, and OpenMP spinning on both
    made the network tests about 10x slower here."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
