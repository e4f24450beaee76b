import numpy as np
import pytest
from hypothesis import HealthCheck, settings

# Compiled kernels make the first example of a run slow; no deadline, fixed derandomised
# search so that a run is reproducible.
settings.register_profile(
    "avgsim",
    deadline=None,
    derandomize=True,
    max_examples=150,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("avgsim")


@pytest.fixture
def rng():
    """A seeded generator: every random draw in the suite is reproducible."""
    return np.random.default_rng(20261212)
