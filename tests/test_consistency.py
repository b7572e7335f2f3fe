"""Consistency tests: one interface, hand-derived decisions, scipy thresholds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import chi2

from scs_jax.consistency import ChiSquare, FixedThreshold, Percent

Z = jnp.array([10.0, 10.3, 9.6, 0.0])
S2 = jnp.array([0.01, 0.04, 0.09, 1.0])
OK = jnp.array([True, True, True, False])


def test_chi_square_decides_by_scipy_threshold():
    w = 1 / np.array([0.01, 0.04, 0.09])
    z = np.array([10.0, 10.3, 9.6])
    x = np.sum(w * z) / np.sum(w)
    d = float(np.sum(w * (z - x) ** 2))
    for pfa in (1e-6, 1e-3, 0.05, 0.4):
        reject, stat = ChiSquare(pfa)(Z, S2, OK)
        assert float(stat) == pytest.approx(d, rel=1e-12)
        assert bool(reject) == (d > chi2.isf(pfa, 2))
    assert float(ChiSquare(0.01).threshold(jnp.asarray(2))) == pytest.approx(
        chi2.isf(0.01, 2), rel=1e-9
    )


def test_fixed_threshold_and_percent_are_range_tests():
    reject, stat = FixedThreshold(0.6)(Z, S2, OK)
    assert float(stat) == pytest.approx(0.7) and bool(reject)
    assert not bool(FixedThreshold(0.75)(Z, S2, OK)[0])
    reject, stat = Percent(5.0)(Z, S2, OK)
    assert float(stat) == pytest.approx(100 * 0.7 / np.mean([10.0, 10.3, 9.6]))
    assert bool(reject) and not bool(Percent(8.0)(Z, S2, OK)[0])


@pytest.mark.parametrize("test", [ChiSquare(1e-3), FixedThreshold(0.0), Percent(0.0)])
def test_a_single_value_is_never_tested(test):
    reject, _ = test(Z, S2, jnp.array([True, False, False, False]))
    assert not bool(reject)


@pytest.mark.parametrize("test", [ChiSquare(0.01), FixedThreshold(0.5), Percent(3.0)])
def test_same_interface_under_jit_and_vmap(test):
    z = jnp.stack([Z, Z + jnp.array([0.0, 2.0, 0.0, 0.0])])
    reject, stat = jax.jit(jax.vmap(test, in_axes=(0, None, None)))(z, S2, OK)
    assert reject.shape == (2,) and stat.shape == (2,) and bool(reject[1])
