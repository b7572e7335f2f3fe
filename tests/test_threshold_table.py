"""The chi-square threshold table `diagnose` builds on the host (scipy) equals the JAX
inverse CDF's (`stats.chi2_threshold`, what a traced P(FA) uses) to that function's
stated accuracy, and both equal scipy.stats.chi2.isf."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import chi2

from scs_jax._testing import inputs as _inputs
from scs_jax.consistency import ChiSquare, FixedThreshold, Percent

_chi2_table, _threshold_kernel = _inputs._chi2_table, _inputs._threshold_kernel
_thresholds = _inputs._thresholds

PFA = np.array([1e-9, 1e-4, 0.003, 0.01, 0.2, 0.5, 0.9])


@pytest.mark.parametrize("x64, dtype, rtol", [(True, "float64", 1e-13), (False, "float32", 4e-6)])
def test_host_table_equals_the_jax_kernel_and_scipy(x64, dtype, rtol):
    with jax.enable_x64(x64):
        test = ChiSquare(jnp.asarray(PFA))
        host = np.asarray(_thresholds(None, test, jnp.dtype(dtype), 12, PFA.size))
        kernel = np.asarray(_threshold_kernel(test, jnp.dtype(dtype), 12, PFA.size))
    assert host.dtype == np.dtype(dtype) and host.shape == (12, PFA.size)
    # P(FA) held at JAX's default precision first, as a traced one would be.
    want = chi2.isf(PFA.astype(dtype).astype(float)[None, :], np.arange(1, 13)[:, None])
    np.testing.assert_allclose(host, want.astype(dtype), rtol=np.finfo(dtype).eps)
    np.testing.assert_allclose(kernel, host, rtol=rtol)


def test_scalar_pfa_fills_every_test():
    t = np.asarray(_chi2_table(0.01, np.float64, np.dtype(np.float64), 3, 5))
    np.testing.assert_array_equal(t, np.broadcast_to(chi2.isf(0.01, [[1], [2], [3]]), (3, 5)))


def test_unresolvable_pfas_give_infinite_and_zero_thresholds_as_the_kernel_does():
    # float32: 1e-300 rounds to 0 (infinite threshold), 1 - 1e-9 to 1 (zero threshold);
    # a float64 subnormal P(FA) is below tiny, which the kernel also gives as +inf.
    pfa = np.array([1e-300, 1 - 1e-9, 0.5])
    t32 = np.asarray(_chi2_table(pfa, np.float32, np.dtype(np.float32), 2, 3))
    assert np.isinf(t32[:, 0]).all() and (t32[:, 1] == 0).all() and np.isfinite(t32[:, 2]).all()
    t64 = np.asarray(
        _chi2_table(np.array([1e-320, 1e-300]), np.float64, np.dtype(np.float64), 1, 2)
    )
    assert np.isinf(t64[0, 0]) and t64[0, 1] == pytest.approx(chi2.isf(1e-300, 1), rel=1e-14)
    with jax.enable_x64(True):
        k = np.asarray(
            _threshold_kernel(ChiSquare(jnp.asarray([1e-320, 1e-300])), jnp.dtype("float64"), 1, 2)
        )
    assert np.isinf(k[0, 0])


@pytest.mark.parametrize(
    "test",
    [
        ChiSquare(0.01),
        ChiSquare(np.full(7, 0.01)),
        ChiSquare([0.01, 0.02]),
        FixedThreshold(1.0),
        FixedThreshold(np.ones(4)),
        Percent(np.ones(2)),
    ],
    ids=repr,
)
def test_threshold_shape_of_the_built_in_tests_is_what_tracing_gives(test):
    # `_inputs._threshold_shape` reads the built-in tests' parameter shape instead of
    # tracing `threshold`; the traced shape is the oracle.
    dof = jax.ShapeDtypeStruct((), jnp.int32)
    assert _inputs._threshold_shape(test) == jax.eval_shape(test.threshold, dof).shape
