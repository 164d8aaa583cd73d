# Import the package first so its headless MuJoCo default (MUJOCO_GL=egl without a
# display) is in place before any test module imports mujoco.
import os

import pytest
from hypothesis import settings

import viper_sim  # noqa: F401

# Hypothesis draws the same examples on every run (CI included): a red test stays red and a
# green one does not turn red on another machine's luck. HYPOTHESIS_PROFILE=explore draws fresh
# examples for a local bug hunt.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


if os.environ.get("MUTANT_UNDER_TEST"):
    # Under mutmut (tests/run_mutation.py) every mutant runs in a process forked after earlier
    # tests: results memoised with functools caches (ray fans, line tables, supercover lines)
    # would hide a mutant in the code that computed them. Start each test with empty caches.
    import functools
    import sys

    @pytest.fixture(autouse=True)
    def _fresh_function_caches():
        for name, module in list(sys.modules.items()):
            if name.startswith("viper_sim"):
                for value in list(vars(module).values()):
                    if isinstance(value, functools._lru_cache_wrapper):
                        value.cache_clear()
        yield


@pytest.fixture
def one_torch_thread():
    """Torch on one thread: the machine's 2 cores are shared, and OpenMP spinning on both
    made the network tests about 10x slower here."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def sitl_build():
    """The built Betaflight SITL (``viper-sim firmware betaflight``); without it the test skips, naming that."""
    # deferred: only the firmware tests need the build module
    from viper_sim.mavlink.betaflight_build import find_sitl, missing_reason

    build = find_sitl()
    if build is None:
        pytest.skip(missing_reason())
    return build
