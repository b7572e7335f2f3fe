"""`GlobalParity(relinearize=True)` on a nonlinear model: every suspension solved by its
own Gauss–Newton, as the per-trial reference (`scs_jax.reference.global_`) solves it; and
`isolability(mode="global")` reaching the linear limit there."""

import jax.numpy as jnp
import numpy as np
import pytest

import scs_jax as scs
from scs_jax.reference import global_ as reference_global
from scs_jax.suspensions import candidate_masks

K, C, Q = 0.8, 2.0, 1e-4
SIGMA = {
    "speed_sensor": ("speed", 0.01),
    "head_sensor": ("head", 0.02),
    "main_flow": ("q_main", 0.03),
    "bypass_flow": ("q_bypass", 0.02),
    "out_flow": ("q_out", 0.05),
}


def _cooling_loop():
    """Notebook 05's loop: pump head ∝ speed, pipe flow = C √head (nonlinear), a junction."""
    reverse = scs.Relation(
        ("q_main",), "head", lambda q: (q / C) ** 2, lambda q: Q * (2 * q / C**2) ** 2
    )
    comps = [
        scs.Gain("pump", "speed", "head", k=K, q=Q),
        scs.Function("pipe", "head", "q_main", lambda h: C * jnp.sqrt(h), q=Q, reverse=[reverse]),
        scs.Adder("junction", ("q_main", "q_bypass"), "q_out"),
    ]
    sensors = [scs.Sensor(n, node, sd) for n, (node, sd) in SIGMA.items()]
    return scs.Model(comps, sensors, [scs.Group("flow_transmitter", ("main_flow", "out_flow"))])


def _nominal():
    head = K * 2.5
    return np.array([2.5, head, C * np.sqrt(head), 0.7, C * np.sqrt(head) + 0.7])


def test_global_isolability_reaches_the_linear_limit_on_a_nonlinear_model():
    model = _cooling_loop().build()
    lin = scs.linear_isolability(model, _nominal())
    iso = scs.isolability(model, _nominal(), mode="global")
    np.testing.assert_array_equal(iso.matrix, lin.matrix)
    assert iso.suspects("pump") == ["pump", "speed_sensor"]
    # Solved at the unsuspended linearization, the fault's second-order residual rejects
    # every suspension of the pump's fault at vanishing noise: no suspect at all.
    first_order = scs.isolability(model, _nominal(), mode=scs.GlobalParity())
    assert first_order.detectable[0] and first_order.suspects("pump") == []


def test_relinearized_suspensions_equal_the_per_trial_reference():
    model = _cooling_loop().build()
    rng = np.random.default_rng(0)
    sd = np.array([s for _, s in SIGMA.values()])
    z = _nominal() + rng.normal(0.0, 1.0, (6, 5)) * sd
    z[:3, 0] += 0.3  # a large speed fault (30 σ): far from the linearization
    names, masks = candidate_masks(model, "singles")
    mode = scs.GlobalParity(relinearize=True)
    d, dof = (np.asarray(a) for a in mode.statistics(model, z, masks))
    d0, _ = (np.asarray(a) for a in scs.GlobalParity().statistics(model, z, masks))
    for t in range(len(z)):
        nominal = reference_global.fit(model, z[t])
        for k in range(len(names)):
            ref = reference_global.fit(model, z[t], masks[k], x0=nominal.estimate)
            assert dof[t, k] == ref.dof
            np.testing.assert_allclose(d[t, k], ref.statistic, rtol=1e-6, atol=1e-8)
    # Where it matters: suspending the faulty pump chain, the first-order solve is off.
    pump = names.index("pump")
    assert np.all(np.abs(d0[:3, pump] - d[:3, pump]) > 1e-3 * np.maximum(d[:3, pump], 1.0))


@pytest.mark.parametrize("relinearize", [1, "yes"])
def test_relinearize_must_be_a_bool(relinearize):
    with pytest.raises(ValueError, match="relinearize must be True or False"):
        scs.GlobalParity(relinearize=relinearize)


def test_relinearize_changes_nothing_on_a_linear_model():
    from scs_jax.examples.adder_gains import adder_gains, adder_gains_readings

    model = adder_gains()
    rng = np.random.default_rng(1)
    z = adder_gains_readings() + rng.normal(0.0, 0.01, (20, 5))
    z[:10, 4] += 0.1
    a = scs.diagnose(model, z, pfa=0.01, mode=scs.GlobalParity(solver="per_trial"))
    b = scs.diagnose(
        model, z, pfa=0.01, mode=scs.GlobalParity(solver="per_trial", relinearize=True)
    )
    np.testing.assert_array_equal(np.asarray(a.suspects), np.asarray(b.suspects))
    assert np.asarray(a.detected)[:10].all()
