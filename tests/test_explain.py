"""`scs.explain`: one trial's values per node, against the engine's batch diagnosis."""

import numpy as np
import pytest

import scs_jax as scs
from scs_jax.examples.adder_gains import adder_gains, adder_gains_readings


def _readings(n=40, seed=0):
    rng = np.random.default_rng(seed)
    z = adder_gains_readings() + rng.normal(0.0, 0.01, (n, 5))
    z[: n // 2, 4] += 0.2  # adder output biased by 20 σ
    z[-3:, 1] = np.nan  # m_sensor missing
    return z


def test_explain_equals_the_engine_node_by_node_and_candidate_by_candidate():
    model = adder_gains()
    z = _readings()
    d = scs.diagnose(model, z, pfa=0.01)
    for t in range(len(z)):
        e = scs.explain(model, z[t], pfa=0.01)
        nodes = d.nodes
        np.testing.assert_allclose(
            [n.statistic for n in e.nodes], np.asarray(nodes.statistic)[t], rtol=1e-8, atol=1e-9
        )
        np.testing.assert_array_equal([n.dof for n in e.nodes], np.asarray(nodes.dof)[t])
        np.testing.assert_allclose(
            [n.threshold for n in e.nodes], np.asarray(nodes.threshold)[t], rtol=1e-9
        )
        assert bool(e.rejected) == bool(d.detected[t])
        if d.detected[t]:  # a suspect is a suspension under which no node rejects
            for k, name in enumerate(d.candidate_names):
                under = scs.explain(model, z[t], pfa=0.01, suspend=name)
                assert (not under.rejected) == bool(d.suspects[t, k]), (t, name)


def test_explain_lists_each_value_with_its_origin_and_drops_suspended_ones():
    model = adder_gains()
    z = adder_gains_readings()[0].copy()
    z[4] = 0.0  # Fig. 5: the adder's output reads 0
    e = scs.explain(model, z)
    s = e.node("s")
    # Hand: s from its sensor (0) and the adder's forward m + n = 2 + 8 = 10, σ² 1e-4 and
    # 2e-4 (the sum of the two sensors' variances): D = 10² / 3e-4.
    assert [v.origin for v in s.values] == ["sensor s_sensor", "adder: m, n -> s"]
    np.testing.assert_allclose([v.value for v in s.values], [0.0, 10.0], atol=1e-12)
    np.testing.assert_allclose(s.statistic, 100.0 / 3e-4, rtol=1e-9)
    assert s.reject and "REJECT" in str(e) and "adder: m, n -> s" in str(e)
    off = scs.explain(model, z, suspend="s_sensor").node("s")
    assert "sensor s_sensor" not in [v.origin for v in off.values]
    assert scs.explain(model, z, suspend=("adder", "s_sensor")).suspended == ("adder", "s_sensor")


def test_explain_refuses_a_batch_unknown_names_and_pfa_with_test():
    model = adder_gains()
    with pytest.raises(ValueError, match=r"one trial's readings, shape \(5,\)"):
        scs.explain(model, adder_gains_readings())
    with pytest.raises(ValueError, match="nosuch"):
        scs.explain(model, adder_gains_readings()[0], suspend="nosuch")
    with pytest.raises(ValueError, match="not both"):
        scs.explain(model, adder_gains_readings()[0], pfa=0.01, test=scs.FixedThreshold(1.0))
    with pytest.raises(KeyError, match="No node 'q'"):
        scs.explain(model, adder_gains_readings()[0]).node("q")
