"""The column forms of the node tests (`statistic_columns`, `node_wls_columns`): the
family kernels' elementwise folds give the vector forms' values, on random nodes with
the edge cases (missing values, exact values that agree or conflict, NaN values,
negative variances, one or no value)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from scs_jax.consistency import AbstractConsistencyTest, ChiSquare, FixedThreshold, Percent
from scs_jax.parity import node_wls, node_wls_columns, where


def _nodes(rng, n, m):
    """n random nodes of m values each: z, s2, valid [n, m] with edge cases mixed in."""
    z = rng.normal(size=(n, m)) * rng.choice([1.0, 1e3], size=(n, 1))
    s2 = rng.uniform(0.01, 3.0, size=(n, m))
    valid = rng.uniform(size=(n, m)) > 0.2
    kind = rng.integers(0, 6, size=(n, m))
    s2[kind == 1] = 0.0  # exact values
    z[kind == 2] = np.nan  # a relation that returned NaN
    s2[kind == 3] = -1.0  # a variance that came out negative
    agree = rng.uniform(size=n) < 0.3  # some nodes' exact values agree exactly
    for i in np.flatnonzero(agree):
        z[i, kind[i] == 1] = z[i, 0]
    return z, s2, valid


def _columns(a):
    return [a[:, c] for c in range(a.shape[1])]


@pytest.mark.parametrize("m", [1, 2, 3, 5, 8])
def test_node_wls_columns_equals_node_wls(m):
    rng = np.random.default_rng(m)
    z, s2, valid = (jnp.asarray(x) for x in _nodes(rng, 400, m))
    want = jax.vmap(node_wls)(z, s2, valid)
    got = node_wls_columns(_columns(z), _columns(s2), _columns(valid))
    for name in ("estimate", "variance", "statistic", "dof"):
        w, g = np.asarray(getattr(want, name)), np.asarray(getattr(got, name))
        # Same formulas, sums in the same order: equal to the last bit, inf and NaN alike.
        np.testing.assert_array_equal(g, w, err_msg=name)


class _Spread(AbstractConsistencyTest):
    """A user's test without a column form: the default stacks and maps `statistic`."""

    limit: float = 1.0

    def statistic(self, values, variances, valid):
        return jnp.sum(jnp.where(valid, jnp.abs(values), 0.0)), jnp.sum(valid, dtype=jnp.int32)

    def threshold(self, dof):
        return jnp.asarray(self.limit)


@pytest.mark.parametrize(
    "test", [ChiSquare(0.01), FixedThreshold(0.5), Percent(10.0), _Spread()], ids=type
)
@pytest.mark.parametrize("m", [1, 2, 4])
def test_statistic_columns_equals_statistic(test, m):
    rng = np.random.default_rng(10 + m)
    z, s2, valid = (jnp.asarray(x) for x in _nodes(rng, 300, m))
    want_stat, want_dof = jax.vmap(test.statistic)(z, s2, valid)
    # A batch of nodes and trials: columns of shape [20, 15].
    cols = [[c.reshape(20, 15) for c in _columns(a)] for a in (z, s2, valid)]
    stat, dof = test.statistic_columns(*cols)
    assert stat.shape == dof.shape == (20, 15)
    np.testing.assert_array_equal(np.asarray(stat).ravel(), np.asarray(want_stat))
    np.testing.assert_array_equal(np.asarray(dof).ravel(), np.asarray(want_dof))


@pytest.mark.parametrize(
    "test", [ChiSquare(0.01), FixedThreshold(0.5), Percent(10.0), _Spread()], ids=type
)
def test_fit_columns_is_the_statistic_and_the_wls_fit(test):
    # The kernels' nodes that report an estimate call fit_columns once; ChiSquare's
    # override reuses its fit, the default computes node_wls_columns beside the test.
    rng = np.random.default_rng(7)
    cols = [_columns(jnp.asarray(a)) for a in _nodes(rng, 200, 3)]
    stat, dof, fit = test.fit_columns(*cols)
    want_stat, want_dof = test.statistic_columns(*cols)
    want_fit = node_wls_columns(*cols)
    np.testing.assert_array_equal(np.asarray(stat), np.asarray(want_stat))
    np.testing.assert_array_equal(np.asarray(dof), np.asarray(want_dof))
    for name in ("estimate", "variance", "statistic", "dof"):
        np.testing.assert_array_equal(
            np.asarray(getattr(fit, name)), np.asarray(getattr(want_fit, name)), err_msg=name
        )


_F32, _I32 = np.float32, np.int32


@pytest.mark.parametrize(
    "x, y",
    [
        (np.arange(6, dtype=_F32).reshape(2, 3), 0.0),  # array and a float
        (-np.inf, np.arange(3, dtype=_F32)),  # a float first, broadcast over rows
        (np.arange(3, dtype=_I32), 7),  # int array, int scalar
        (np.ones((2, 3), _F32), np.zeros((1, 3), _F32)),  # broadcast size-1 axis
        (np.ones(3, bool), False),
    ],
)
def test_where_is_jnp_where(x, y):
    # parity.where is lax.select where that gives jnp.where's result; dtype included.
    # (Mixed kinds, which it leaves to jnp.where, are errors under strict promotion.)
    cond = np.array([[True, False, True], [False, False, True]])
    xs, ys = (jnp.asarray(a) if isinstance(a, np.ndarray) else a for a in (x, y))
    got, want = where(jnp.asarray(cond), xs, ys), jnp.where(cond, xs, ys)
    assert got.dtype == want.dtype and got.shape == want.shape
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    traced = jax.jit(lambda c, a: where(c, a, ys))(cond, xs)
    np.testing.assert_array_equal(np.asarray(traced), np.asarray(want))
