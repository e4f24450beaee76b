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


def pytest_collection_modifyitems(config, items):
    """The tests marked slow first (a stable sort, the same on every worker): the workers
    start on the long ones and the short ones fill the end, so that neither waits idle for
    the other's last long test."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
