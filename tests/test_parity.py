"""Parity space: node WLS and general H against hand-derived values and NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from scs_jax.parity import node_wls, parity


def _wls_numpy(z, s2):
    w = 1 / s2
    x = np.sum(w * z) / np.sum(w)
    return x, 1 / np.sum(w), np.sum(w * (z - x) ** 2)


def test_node_wls_matches_hand_values():
    z = jnp.array([1.0, 2.0, 4.0])
    s2 = jnp.array([1.0, 1.0, 4.0])
    fit = node_wls(z, s2, jnp.ones(3, bool))
    # x̂ = (1 + 2 + 1) / 2.25 = 16/9; D = (7/9)² + (2/9)² + (20/9)²/4
    assert fit.estimate == pytest.approx(16 / 9, rel=1e-14)
    assert fit.variance == pytest.approx(1 / 2.25, rel=1e-14)
    assert fit.statistic == pytest.approx((49 + 4 + 100) / 81, rel=1e-14)
    assert int(fit.dof) == 2


def test_node_wls_random_against_numpy():
    rng = np.random.default_rng(0)
    for _ in range(50):
        m = rng.integers(2, 9)
        z, s2 = rng.normal(size=m), rng.uniform(0.1, 3, size=m)
        x, v, d = _wls_numpy(z, s2)
        fit = node_wls(jnp.asarray(z), jnp.asarray(s2), jnp.ones(m, bool))
        np.testing.assert_allclose(
            [fit.estimate, fit.variance, fit.statistic], [x, v, d], rtol=1e-12
        )


def test_invalid_values_drop_out_and_never_leak_nan():
    z = jnp.array([1.0, jnp.nan, 3.0, jnp.inf])
    s2 = jnp.array([1.0, jnp.nan, 1.0, 1.0])
    valid = jnp.array([True, False, True, False])
    fit = node_wls(z, s2, valid)
    assert float(fit.estimate) == 2.0 and float(fit.statistic) == 2.0 and int(fit.dof) == 1
    grad = jax.grad(lambda z: node_wls(z, s2, valid).statistic)(z)
    assert np.all(np.isfinite(grad)) and float(grad[1]) == 0.0


def test_fewer_than_two_values_has_zero_dof():
    fit = node_wls(jnp.array([5.0, 1.0]), jnp.array([1.0, 1.0]), jnp.array([True, False]))
    assert int(fit.dof) == 0 and float(fit.statistic) == 0.0 and float(fit.estimate) == 5.0
    empty = node_wls(jnp.array([5.0]), jnp.array([1.0]), jnp.array([False]))
    assert int(empty.dof) == 0 and np.isfinite(float(empty.estimate))


def test_exact_value_fixes_estimate_and_is_the_small_sigma_limit():
    z = jnp.array([1.0, 1.5, 0.5])
    valid = jnp.ones(3, bool)
    exact = node_wls(z, jnp.array([0.0, 0.25, 1.0]), valid)
    assert float(exact.estimate) == 1.0 and float(exact.variance) == 0.0
    assert float(exact.statistic) == pytest.approx(0.25 / 0.25 + 0.25 / 1.0, rel=1e-14)
    limit = node_wls(z, jnp.array([1e-14, 0.25, 1.0]), valid)
    assert float(limit.statistic) == pytest.approx(float(exact.statistic), rel=1e-9)


def test_two_exact_values_reject_only_when_they_differ():
    valid = jnp.ones(3, bool)
    s2 = jnp.array([0.0, 0.0, 1.0])
    agree = node_wls(jnp.array([2.0, 2.0, 3.0]), s2, valid)
    assert float(agree.statistic) == 1.0
    differ = node_wls(jnp.array([2.0, 2.1, 3.0]), s2, valid)
    assert float(differ.statistic) == np.inf and not np.isnan(float(differ.estimate))


def test_general_parity_against_numpy_and_node_case():
    rng = np.random.default_rng(1)
    H = rng.normal(size=(6, 2))
    s2 = rng.uniform(0.2, 2.0, size=6)
    z = H @ np.array([1.0, -2.0]) + rng.normal(size=6) * np.sqrt(s2)
    W = np.diag(1 / s2)
    x = np.linalg.solve(H.T @ W @ H, H.T @ W @ z)
    f = z - H @ x
    fit = parity(jnp.asarray(H), jnp.asarray(z), jnp.asarray(s2), jnp.ones(6, bool))
    np.testing.assert_allclose(fit.estimate, x, rtol=1e-10)
    np.testing.assert_allclose(fit.residual, f, rtol=1e-9, atol=1e-12)
    assert float(fit.statistic) == pytest.approx(f @ W @ f, rel=1e-10)
    assert int(fit.dof) == 4
    # H = ones reproduces the node case, including exact values and masks.
    zn, s2n = jnp.array([1.0, 1.5, 0.5, 9.0]), jnp.array([0.0, 0.25, 1.0, 1.0])
    valid = jnp.array([True, True, True, False])
    gen, node = parity(jnp.ones((4, 1)), zn, s2n, valid), node_wls(zn, s2n, valid)
    assert float(gen.statistic) == pytest.approx(float(node.statistic), rel=1e-9)
    assert float(gen.estimate[0]) == pytest.approx(float(node.estimate), rel=1e-12)
    assert int(gen.dof) == int(node.dof)


def test_vmapped_weighted_mean_float32_matches_float64():
    """Regression guard for jax-ml/jax#39103 (jaxlib 0.10.2 miscompiled this in float32)."""
    rng = np.random.default_rng(2)
    z = rng.normal(size=(4096, 7)) * 10 + 100
    s2 = rng.uniform(0.01, 5.0, size=(4096, 7))
    valid = rng.random((4096, 7)) > 0.2
    f = jax.jit(jax.vmap(node_wls))
    f64 = f(jnp.asarray(z), jnp.asarray(s2), jnp.asarray(valid))
    f32 = f(jnp.asarray(z, jnp.float32), jnp.asarray(s2, jnp.float32), jnp.asarray(valid))
    assert f32.estimate.dtype == jnp.float32
    np.testing.assert_allclose(f32.estimate, f64.estimate, rtol=1e-5)
    np.testing.assert_allclose(f32.statistic, f64.statistic, rtol=2e-3, atol=1e-3)
    # The plain weighted mean, written as the issue reported it.
    wmean = jax.jit(jax.vmap(lambda z, w: jnp.sum(w * z) / jnp.sum(w)))
    w = 1 / s2
    np.testing.assert_allclose(
        wmean(jnp.asarray(z, jnp.float32), jnp.asarray(w, jnp.float32)),
        np.sum(w * z, 1) / np.sum(w, 1),
        rtol=1e-5,
    )
