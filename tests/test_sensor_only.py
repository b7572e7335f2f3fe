"""Nodes of redundant sensors with no component (the thesis's low-level case, Fig. 9):
a model of sensors only, or such a node beside components."""

import numpy as np
import pytest
from scipy import stats

import scs_jax as scs
from scs_jax.low_level import redundant_check
from scs_jax.reference import one_pass as reference

SIGMA = np.array([0.1, 0.1, 0.2])


def _gyros():
    sensors = [scs.Sensor(f"g{k + 1}", "rate", float(s)) for k, s in enumerate(SIGMA)]
    return scs.Model([], sensors).build()


def _readings(n=300, seed=0):
    rng = np.random.default_rng(seed)
    z = 1.0 + rng.normal(0.0, SIGMA, (n, 3))
    z[n // 3 : 2 * n // 3, 1] += 1.0  # g2 biased by 10 σ in a third of the trials
    z[-5:, 0] = np.nan  # g1 missing in five trials
    return z


@pytest.mark.parametrize("mode", ["one_pass", "global"])
def test_sensor_only_node_statistic_is_the_hand_parity_test(mode):
    model = _gyros()
    z = _readings()
    d = scs.diagnose(model, z, pfa=0.01, mode=mode)
    # By hand: WLS of the available readings, D = Σ (z − x̂)²/σ², dof = m − 1, χ² test.
    w = np.where(np.isfinite(z), 1 / SIGMA**2, 0.0)
    zz = np.nan_to_num(z)
    xhat = (w * zz).sum(1) / w.sum(1)
    stat = (w * (zz - xhat[:, None]) ** 2).sum(1)
    dof = np.isfinite(z).sum(1) - 1
    reject = stat > stats.chi2.isf(0.01, dof)
    np.testing.assert_allclose(np.asarray(d.nodes.statistic)[:, 0], stat, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(d.nodes.dof)[:, 0], dof)
    np.testing.assert_array_equal(np.asarray(d.detected), reject)
    assert reject[100:200].all() and reject[:100].mean() < 0.05


@pytest.mark.parametrize("method", ["auto", "unrolled", "vmap"])
def test_sensor_only_isolation_is_leave_one_out_and_matches_the_reference(method):
    model = _gyros()
    z = _readings(120, seed=1)
    d = scs.diagnose(model, z, pfa=0.01, method=method)
    ref = reference.diagnose(model, z, pfa=0.01)
    np.testing.assert_array_equal(np.asarray(d.suspects), np.asarray(ref.suspects))
    # Leave-one-out by hand: g_k explains the rejection iff the others pass (or are one).
    sus = np.asarray(d.suspects)
    for t in np.flatnonzero(np.asarray(d.detected)):
        for k in range(3):
            rest = [j for j in range(3) if j != k and np.isfinite(z[t, j])]
            w = 1 / SIGMA[rest] ** 2
            x = (w * z[t, rest]).sum() / w.sum()
            s = (w * (z[t, rest] - x) ** 2).sum()
            ok = len(rest) < 2 or s <= stats.chi2.isf(0.01, len(rest) - 1)
            assert sus[t, k] == ok, (t, k)
    assert sus[40:80, 1].mean() > 0.9  # the biased g2 is a suspect (others pass at 99 %)


def test_sensor_only_model_agrees_with_the_low_level_redundant_check():
    z = _readings(200, seed=2)
    d = scs.diagnose(_gyros(), z, pfa=0.005)
    low = redundant_check(z, SIGMA, 0.005)
    np.testing.assert_array_equal(np.asarray(d.detected), np.asarray(low.reject))
    np.testing.assert_allclose(np.asarray(d.nodes.statistic)[:, 0], low.statistic, rtol=1e-9)


def test_a_redundant_sensor_node_beside_components():
    model = scs.Model(
        [scs.Gain("pump", "power", "flow", k=2.0)],
        [
            scs.Sensor("pm", "power", 0.05),
            scs.Sensor("fm", "flow", 0.1),
            scs.Sensor("t1", "temp", 1.0),
            scs.Sensor("t2", "temp", 1.0),
        ],
    ).build()
    assert model.node_names == ("power", "flow", "temp")
    z = np.array([[1.0, 2.0, 20.0, 20.0], [1.0, 2.0, 20.0, 30.0], [1.0, 3.0, 20.0, 20.0]])
    d = scs.diagnose(model, z, pfa=0.01)
    assert [d.suspect_names(t) for t in range(3)] == [[], ["t1", "t2"], ["pump", "pm", "fm"]]


def test_models_that_can_check_nothing_or_dangle_a_sensor_are_refused():
    with pytest.raises(ValueError, match="no components and no sensors"):
        scs.Model([], []).build()
    with pytest.raises(ValueError, match="no node with two or more sensors"):
        scs.Model([], [scs.Sensor("g1", "rate", 0.1)]).build()
    with pytest.raises(ValueError, match="Sensor 't1' is attached to node 'temp'"):
        scs.Model(
            [scs.Gain("pump", "power", "flow", k=2.0)],
            [scs.Sensor("pm", "power", 0.05), scs.Sensor("t1", "temp", 1.0)],
        ).build()
