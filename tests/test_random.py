"""The compiled normal generator against scipy: distribution, tails, determinism."""

import numpy as np
import pytest
from scipy import stats
from scipy.special import ndtri

from avgsim.optics._random import fill_normal, inverse_normal_cdf, seed_state


def test_acklam_inverse_cdf_matches_scipy():
    p = np.concatenate(
        [np.logspace(-300, -1, 500), np.linspace(0.01, 0.99, 500), 1 - np.logspace(-15, -1, 500)]
    )
    x = np.array([inverse_normal_cdf(v) for v in p])
    ref = ndtri(p)
    assert np.max(np.abs(x - ref) / np.maximum(np.abs(ref), 1e-3)) < 1.2e-9


def test_ziggurat_normals_are_standard_normal():
    """KS test on 2e6 draws (p > 1e-3 fails one run in a thousand by chance; the seed is
    fixed) and tail fractions within 5 standard errors of the normal's."""
    z = np.empty(2_000_000)
    fill_normal(seed_state(11), z)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    assert abs(z.mean()) < 5 / np.sqrt(z.size)
    assert abs(z.var() - 1) < 5 * np.sqrt(2 / z.size)
    for k in (1.0, 2.0, 3.0, 4.0):
        p = 2 * stats.norm.sf(k)
        se = np.sqrt(p * (1 - p) / z.size)
        assert abs(np.mean(np.abs(z) > k) - p) < 5 * se, k


def test_seeded_and_reproducible():
    a, b, c = (np.empty(1000) for _ in range(3))
    fill_normal(seed_state(5), a)
    fill_normal(seed_state(5), b)
    fill_normal(seed_state([5, 1]), c)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    with pytest.raises(TypeError):
        seed_state("five")
