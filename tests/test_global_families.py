"""The global mode's rows by relation families (`scs_jax.modes.global_.assembly`):
residuals, variances, Jacobian and initial guess equal a plain evaluation relation by
relation (`reference_global`'s rows, central differences, a breadth-first fill), with
per-trial params; and the traced rows grow with the kinds, not with the relations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from scs_jax._testing import global_rows, reference_global
from scs_jax.apps.spacecraft.model import spacecraft_model
from scs_jax.model import Gain, Model, Sensor
from scs_jax.modes.global_ import assembly, param_fields, trial
from scs_jax.modes.global_ import jacobian as _jacobian
from scs_jax.modes.global_ import rows as _rows
from scs_jax.modes.global_ import system as _system
from tests.strategies import random_case


def _plain(model, params, x, z):
    """(r, s, row objects, J, x0) of one trial, relation by relation in float64."""
    comps = reference_global._relations(model, params)
    rows = reference_global._rows(model, comps, z)
    rs = np.array([row(x) for _, row, _ in rows], float)
    rows_j = reference_global._rows(model, comps, np.nan_to_num(z))  # J does not read z
    jac = np.zeros((len(rows), model.n_nodes))
    for i, (_, row, reads) in enumerate(rows_j):
        for j in set(reads):  # a row depends on the nodes it reads only
            h = 1e-6 * max(1.0, abs(x[j]))
            e = np.zeros(model.n_nodes)
            e[j] = h
            jac[i, j] = (row(x + e)[0] - row(x - e)[0]) / (2 * h)
    sys = _system(model)
    ok = np.isfinite(z)
    val = {}
    for v, sensors in sys.sensed:
        good = [z[i] for i in sensors if ok[i]]
        val[v] = float(np.mean(good)) if good else 0.0
    for v, ci, li, srcs in sys.filled:
        f = float(comps[ci].relations()[li].fn(*(val[u] for u in srcs)))
        val[v] = f if np.isfinite(f) else 0.0
    x0 = np.array([val.get(v, 0.0) for v in range(model.n_nodes)])
    return rs[:, 0], rs[:, 1], [obj for obj, _, _ in rows], jac, x0


def _compare(model, z, params, x):
    """The families' rows of each trial against `_plain` (params {c: {f: [B, ...]}})."""
    sys = _system(model)
    asm = assembly(model, jnp.float64, param_fields(params))

    @jax.jit
    def families(x, z, p):
        t = trial(asm, model.sensor_sigma, p)
        return (*_rows(t, sys, x, z)[:2], _jacobian(t, sys, x, z), global_rows._initial(t, sys, z))

    for b in range(z.shape[0]):
        p = {c: {f: np.asarray(v)[b] for f, v in fs.items()} for c, fs in params.items()}
        r, s, jac, x0 = families(jnp.asarray(x[b]), jnp.asarray(z[b]), p)
        r_ref, s_ref, objs, jac_ref, x0_ref = _plain(model, p, x[b], z[b])
        np.testing.assert_array_equal(sys.row_object, objs)
        np.testing.assert_allclose(r, r_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s, s_ref, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(jac, jac_ref, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(x0, x0_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("topology", range(12))
def test_random_models_rows_equal_the_plain_evaluation(topology):
    # Random trees and non-trees, user functions, per-trial fields, NaN readings.
    case = random_case(topology, batch=3)
    model = case.declared.build()
    try:
        _system(model)
    except ValueError as e:  # a component without a forward relation: not global
        pytest.skip(str(e))
    x = np.random.default_rng(topology).normal(size=(3, model.n_nodes))
    _compare(model, case.readings, case.params, x)


def test_spacecraft_rows_with_per_trial_params_equal_the_plain_evaluation():
    model = spacecraft_model()
    rng = np.random.default_rng(0)
    z = rng.normal(size=(2, model.n_sensors))
    z[1, 3] = np.nan
    params = {"integrator_x": {"r0": rng.normal(size=2), "v0": rng.normal(size=2)}}
    x = rng.normal(size=(2, model.n_nodes))
    _compare(model, z, params, x)


def _chain(n):
    comps = [Gain(f"g{i}", f"x{i - 1}", f"x{i}", 1.0 + 0.01 * i) for i in range(1, n + 1)]
    sensors = [Sensor(f"s{i}", f"x{i}", 0.1) for i in range(n + 1)]
    return Model(comps, sensors).build()


def test_traced_rows_grow_with_the_kinds_not_the_relations():
    def eqns(model):
        sys = _system(model)
        t = trial(assembly(model, jnp.float64), model.sensor_sigma, {})
        x, z = jnp.zeros(model.n_nodes), jnp.zeros(model.n_sensors)
        return len(jax.make_jaxpr(lambda x: _rows(t, sys, x, z))(x).jaxpr.eqns)

    assert eqns(_chain(10)) == eqns(_chain(200))
