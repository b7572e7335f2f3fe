"""Node consistency tests: small swappable objects with one interface.

    reject, statistic = test(values, variances, valid)

for one node (batch with vmap). A test's parameter (P(FA) or a threshold) is a scalar
or one entry per node; the engine evaluates `threshold(dof)` once per call for every
dof a node can have, then compares inside its kernels, so inverse-CDF work is never
repeated per trial or per suspension.

- `ChiSquare` (SCS, thesis §2.1.2): D > T(P(FA), dof), T from Eq. 2.13.
- `FixedThreshold` (FT, Fesq's Marple, §2.2.1): max − min > T.
- `Percent` (Fesq's second variant): 100 · (max − min) / |x̄| > T, x̄ the plain mean.

A valid value that is NaN (a relation that returned NaN) makes every test's statistic
+inf, so the node rejects, with its dof unchanged; so do a negative or NaN variance
(`ChiSquare`) and values that overflow to inf − inf. A NaN never passes as consistent.
"""

from __future__ import annotations

import abc
import operator
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ._validation import concrete as _concrete
from .parity import NodeFit, fold, node_wls, node_wls_columns, where
from .stats import chi2_threshold

__all__ = ["AbstractConsistencyTest", "ChiSquare", "FixedThreshold", "Percent"]


class AbstractConsistencyTest(eqx.Module):
    """One node's consistency check."""

    @abc.abstractmethod
    def statistic(self, values: Array, variances: Array, valid: Array) -> tuple[Array, Array]:
        """(statistic, dof) for one node; dof = m_valid − 1 (int32)."""

    @abc.abstractmethod
    def threshold(self, dof: Array) -> Array:
        """Threshold for a node with `dof` degrees of freedom: scalar, or [n_nodes]."""

    def statistic_columns(
        self, values: Sequence[Array], variances: Sequence[Array], valid: Sequence[Array]
    ) -> tuple[Array, Array]:
        """`statistic` for a node's m values given as m arrays of one shape (a batch of
        nodes and trials, as the family kernels hold them): (statistic, dof) of that
        shape. The default stacks them and maps `statistic`; the built-in tests
        override it with elementwise folds (one fused loop on XLA:CPU)."""
        shape = jnp.shape(values[0])
        flat = [
            jnp.stack([jnp.reshape(x, (-1,)) for x in a], axis=-1)
            for a in (values, variances, valid)
        ]
        stat, dof = jax.vmap(self.statistic)(*flat)
        return stat.reshape(shape), dof.reshape(shape)

    def fit_columns(
        self, values: Sequence[Array], variances: Sequence[Array], valid: Sequence[Array]
    ) -> tuple[Array, Array, NodeFit]:
        """`statistic_columns` and the node's WLS fit (`parity.node_wls_columns`: the
        estimate and variance a detection reports) of the same values. ChiSquare's
        statistic is that fit's, so it overrides this to compute it once (the
        spacecraft's detection traced it twice)."""
        stat, dof = self.statistic_columns(values, variances, valid)
        return stat, dof, node_wls_columns(values, variances, valid)

    def __call__(self, values: Array, variances: Array, valid: Array) -> tuple[Array, Array]:
        stat, dof = self.statistic(values, variances, valid)
        return (dof >= 1) & (stat > self.threshold(jnp.maximum(dof, 1))), stat


class ChiSquare(AbstractConsistencyTest):
    """SCS: reject when D > χ²⁻¹(1 − P(FA) | dof) (Eqs. 2.8, 2.13).

    `pfa`: scalar, or [n_nodes] (one P(FA) per node), each in (0, 1).
    """

    pfa: Array | float

    def __check_init__(self):
        p = _concrete(self.pfa)
        if p is not None and not np.all((p > 0) & (p < 1)):
            raise ValueError(f"ChiSquare: pfa must lie in (0, 1) at every node; got {p!r}.")

    def statistic(self, values, variances, valid):
        fit = node_wls(values, variances, valid)
        return fit.statistic, fit.dof

    def statistic_columns(self, values, variances, valid):
        return self.fit_columns(values, variances, valid)[:2]

    def fit_columns(self, values, variances, valid):
        fit = node_wls_columns(values, variances, valid)
        return fit.statistic, fit.dof, fit

    def threshold(self, dof):
        dtype = jnp.result_type(jnp.asarray(self.pfa), float)
        return chi2_threshold(self.pfa, jnp.asarray(dof, dtype))


def _range(values: Array, valid: Array) -> Array:
    """max − min of the valid values; +inf if one is NaN or they overflow (inf − inf)."""
    hi = jnp.max(jnp.where(valid, values, -jnp.inf))
    lo = jnp.min(jnp.where(valid, values, jnp.inf))
    spread = hi - lo
    return jnp.where(jnp.sum(valid) >= 2, jnp.where(jnp.isnan(spread), jnp.inf, spread), 0.0)


def _range_columns(values, valid) -> tuple[Array, Array]:
    """`_range` and the valid count over columns (a node's values as m arrays)."""
    hi = fold(jnp.maximum, [where(a, x, -jnp.inf) for x, a in zip(values, valid, strict=True)])
    lo = fold(jnp.minimum, [where(a, x, jnp.inf) for x, a in zip(values, valid, strict=True)])
    count = fold(operator.add, [a.astype(jnp.int32) for a in valid])
    spread = hi - lo
    return where(count >= 2, where(jnp.isnan(spread), jnp.inf, spread), 0.0), count


def _percent(rng: Array, mean: Array) -> Array:
    """100 · range / |mean|; a zero mean is rejected iff the range is > 0."""
    safe = where(mean > 0, mean, 1.0)
    return where(mean > 0, 100 * rng / safe, where(rng > 0, jnp.inf, 0.0))


def _dof(valid: Array) -> Array:
    return jnp.maximum(jnp.sum(valid, dtype=jnp.int32) - 1, 0)


class FixedThreshold(AbstractConsistencyTest):
    """FT: reject when max(values) − min(values) > T; variances are ignored.

    `threshold_value`: scalar or [n_nodes], ≥ 0, in the node's units.
    """

    threshold_value: Array | float

    def __check_init__(self):
        t = _concrete(self.threshold_value)
        if t is not None and not np.all(t >= 0):
            raise ValueError(f"FixedThreshold: threshold_value must be >= 0; got {t!r}.")

    def statistic(self, values, variances, valid):
        return _range(values, valid), _dof(valid)

    def statistic_columns(self, values, variances, valid):
        rng, count = _range_columns(values, valid)
        return rng, jnp.maximum(count - 1, 0)

    def threshold(self, dof):
        return jnp.asarray(self.threshold_value)


class Percent(AbstractConsistencyTest):
    """Fesq's percentage variant: reject when 100 · range / |mean| > T (T in percent).

    A node whose mean is 0 has an undefined percentage; it is rejected iff its range > 0.
    """

    threshold_value: Array | float

    def __check_init__(self):
        t = _concrete(self.threshold_value)
        if t is not None and not np.all(t >= 0):
            raise ValueError(f"Percent: threshold_value must be >= 0 (percent); got {t!r}.")

    def statistic(self, values, variances, valid):
        rng = _range(values, valid)
        n = jnp.maximum(jnp.sum(valid), 1).astype(rng.dtype)
        mean = jnp.abs(jnp.sum(jnp.where(valid, values, 0.0)) / n)
        return _percent(rng, mean), _dof(valid)

    def statistic_columns(self, values, variances, valid):
        rng, count = _range_columns(values, valid)
        total = fold(operator.add, [where(a, x, 0.0) for x, a in zip(values, valid, strict=True)])
        mean = jnp.abs(total / jnp.maximum(count, 1).astype(rng.dtype))
        return _percent(rng, mean), jnp.maximum(count - 1, 0)

    def threshold(self, dof):
        return jnp.asarray(self.threshold_value)
