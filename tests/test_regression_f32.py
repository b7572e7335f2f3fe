"""jax/jaxlib 0.10.2 miscompile a vmapped float32 weighted mean on x86 CPUs
(jax-ml/jax#39103; pyproject.toml pins 0.10.1). The node WLS is exactly that
computation: vmapped in float32 it must equal NumPy's float64 mean to float32 rounding."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from scs_jax.parity import node_wls


def test_vmapped_float32_weighted_mean_matches_numpy():
    rng = np.random.default_rng(0)
    z = rng.normal(5.0, 2.0, (4096, 4))
    var = rng.uniform(0.1, 3.0, (4096, 4))
    valid = rng.random((4096, 4)) < 0.8
    valid[:, 0] = True
    fit = jax.jit(jax.vmap(node_wls))(
        jnp.asarray(z, jnp.float32), jnp.asarray(var, jnp.float32), jnp.asarray(valid)
    )
    w = np.where(valid, 1.0 / var, 0.0)
    mean = (w * z).sum(1) / w.sum(1)
    d = (w * (z - mean[:, None]) ** 2).sum(1)
    np.testing.assert_allclose(np.asarray(fit.estimate), mean, rtol=2e-6, atol=2e-6)
    np.testing.assert_allclose(np.asarray(fit.statistic), d, rtol=2e-4, atol=2e-5)
