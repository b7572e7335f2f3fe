"""Engine: the Figs. 4–7 example, batching, missing data, params, errors, no recompiles."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from scs_jax._testing import lanes, one_pass, planned
from scs_jax.consistency import ChiSquare, FixedThreshold
from scs_jax.diagnosis import diagnose
from scs_jax.examples import adder_gains, adder_gains_readings
from scs_jax.model import Function, Gain, Model, Sensor
from scs_jax.modes import threshold_table

_detect, _isolate = one_pass._detect, one_pass._isolate
_isolate_planned, schedule = planned.isolate, planned.schedule


def test_figs_4_to_7_adder_fault_isolates_to_boundary_superstructure():
    model = adder_gains()
    r = np.concatenate([adder_gains_readings(10.0), adder_gains_readings(0.0)])
    d = diagnose(model, r, pfa=0.01)
    assert d.detected.tolist() == [False, True]
    assert d.suspect_names(1) == ["adder", "s_sensor"]
    assert d.suspect_names(0) == []
    # Fig. 5: the central nodes m and n see the conflict (sensor, forward, reverse).
    m, n = model.node_index("m"), model.node_index("n")
    assert bool(d.nodes.reject[1, m]) and bool(d.nodes.reject[1, n])
    assert int(d.nodes.dof[1, m]) == 2


def test_fixed_threshold_test_gives_the_same_isolation_noise_free():
    model = adder_gains()
    d = diagnose(model, adder_gains_readings(0.0), test=FixedThreshold(0.5))
    assert d.suspect_names(0) == ["adder", "s_sensor"]


def test_nan_in_one_trial_changes_nothing_in_others():
    model = adder_gains(sigma=0.1)
    rng = np.random.default_rng(0)
    r = adder_gains_readings(10.0).repeat(64, 0) + rng.normal(0, 0.1, (64, 5))
    r[::3, 4] += 2.0
    base = diagnose(model, r, pfa=0.05)
    r2 = r.copy()
    r2[5, :] = np.nan
    r2[7, 2] = np.nan
    d2 = diagnose(model, r2, pfa=0.05)
    keep = np.setdiff1d(np.arange(64), [5, 7])
    for a, b in zip(eqx.filter(base, eqx.is_array).nodes, d2.nodes, strict=True):
        np.testing.assert_array_equal(np.asarray(a)[keep], np.asarray(b)[keep])
    np.testing.assert_array_equal(base.suspects[keep], d2.suspects[keep])
    assert not bool(d2.detected[5])  # nothing left to compare
    assert np.all(np.isfinite(np.asarray(d2.nodes.estimate)[7]))


def test_missing_sensor_equals_model_without_it():
    def build(with_m):
        sensors = [
            Sensor(f"{v}_sensor", v, 0.1) for v in ("u", "m", "w", "n", "s") if with_m or v != "m"
        ]
        full = adder_gains(0.1)
        return Model(list(full.components), sensors).build()

    rng = np.random.default_rng(1)
    r = adder_gains_readings(10.0).repeat(32, 0) + rng.normal(0, 0.1, (32, 5))
    r[:10, 4] -= 1.5
    with_nan = r.copy()
    with_nan[:, 1] = np.nan
    a = diagnose(build(True), with_nan, pfa=0.02)
    b = diagnose(build(False), np.delete(r, 1, axis=1), pfa=0.02)
    np.testing.assert_array_equal(a.detected, b.detected)
    keep = [i for i, n in enumerate(a.candidate_names) if n != "m_sensor"]
    np.testing.assert_array_equal(np.asarray(a.suspects)[:, keep], b.suspects)
    np.testing.assert_array_equal(a.nodes.statistic, b.nodes.statistic)


def test_per_trial_params_override_component_fields():
    model = Model(
        [Gain("g", "x", "y", k=1.0)], [Sensor("sx", "x", 0.01), Sensor("sy", "y", 0.01)]
    ).build()
    r = np.array([[1.0, 2.0], [1.0, 3.0]])
    d = diagnose(model, r, pfa=0.01, params={"g": {"k": np.array([2.0, 3.0])}})
    assert not np.any(d.detected)
    assert np.all(diagnose(model, r, pfa=0.01).detected)


def test_float32_follows_readings_and_agrees_with_float64():
    model = adder_gains(sigma=0.1)
    rng = np.random.default_rng(2)
    r = adder_gains_readings(10.0).repeat(200, 0) + rng.normal(0, 0.1, (200, 5))
    r[::2, 0] += 0.6
    d64 = diagnose(model, r, pfa=0.01)
    d32 = diagnose(model, r.astype(np.float32), pfa=0.01)
    assert d32.nodes.statistic.dtype == jnp.float32
    np.testing.assert_allclose(d32.nodes.statistic, d64.nodes.statistic, rtol=1e-3, atol=1e-3)
    close = np.any(np.abs(np.asarray(d64.nodes.statistic - d64.nodes.threshold)) < 1e-2, axis=1)
    np.testing.assert_array_equal(
        np.asarray(d32.suspects)[~close], np.asarray(d64.suspects)[~close]
    )


def test_per_node_pfa_dict_and_thresholds():
    model = adder_gains()
    d = diagnose(model, adder_gains_readings(10.0), pfa={"m": 0.2})
    from scipy.stats import chi2

    m = model.node_index("m")
    assert float(d.nodes.threshold[0, m]) == pytest.approx(chi2.isf(0.2, 2), rel=1e-6)
    assert float(d.nodes.threshold[0, 0]) == pytest.approx(chi2.isf(0.01, 1), rel=1e-6)


def test_pairs_add_every_pair_of_objects():
    model = adder_gains()
    d = diagnose(model, adder_gains_readings(0.0), candidates="pairs")
    n = model.n_objects
    assert len(d.candidate_names) == n + n * (n - 1) // 2
    names = d.suspect_names(0)
    assert "adder" in names and "gain_1+adder" in names and "gain_1+gain_2" not in names


def test_no_recompile_for_same_shapes():
    model = adder_gains()
    from scs_jax.suspensions import candidate_masks

    _, masks = candidate_masks(model)
    detect = eqx.filter_jit(eqx.debug.assert_max_traces(_detect.__wrapped__, max_traces=1))
    isolate = eqx.filter_jit(eqx.debug.assert_max_traces(_isolate.__wrapped__, max_traces=1))
    planned = eqx.filter_jit(
        eqx.debug.assert_max_traces(_isolate_planned.__wrapped__, max_traces=1)
    )
    lane_detect = eqx.filter_jit(
        eqx.debug.assert_max_traces(lanes.detect.__wrapped__, max_traces=1)
    )
    sched = schedule(model, masks)
    for adder_out in (10.0, 0.0, 3.0):
        r = jnp.asarray(adder_gains_readings(adder_out))
        for pfa in (0.01, 0.05):
            test = ChiSquare(jnp.asarray(pfa))
            table = threshold_table(model, test, r.dtype)
            detect(model, r, {}, test, table)
            isolate(model, r, {}, jnp.asarray(masks), test, table, 256)
            planned(model, r, {}, sched, test, table)
            lane_detect(model, r, {}, test, table)


def test_compacted_isolation_equals_isolating_every_trial():
    model = adder_gains(sigma=0.1)
    rng = np.random.default_rng(3)
    r = adder_gains_readings(10.0).repeat(300, 0) + rng.normal(0, 0.1, (300, 5))
    r[rng.random(300) < 0.1, 4] += 1.0
    r[rng.random(300) < 0.05, 0] -= 0.7
    a = diagnose(model, r, pfa=0.01, compact=True)
    assert 0 < int(np.sum(a.detected)) < 300
    for method in ("planned", "vmap"):
        b = diagnose(model, r, pfa=0.01, compact=False, method=method, chunk=64)
        np.testing.assert_array_equal(a.suspects, b.suspects)
        np.testing.assert_array_equal(a.isolated, b.isolated)


def test_planned_isolation_equals_vmap_over_masks_on_the_spacecraft():
    from scs_jax.apps.spacecraft import faults as F
    from scs_jax.apps.spacecraft.model import spacecraft_model
    from scs_jax.apps.spacecraft.params import SpacecraftParams
    from scs_jax.apps.spacecraft.simulator import simulate

    p = SpacecraftParams()
    model = spacecraft_model(p)
    faults = F.concat(
        F.thruster_stuck_off(64, 5),
        F.sensor_bias(64, "accel_x", 0.02),
        F.sensor_bias(64, "cmd_3", 0.5),
        F.no_fault(64),
    )
    sim = simulate(p, jax.random.PRNGKey(0), faults.n_trials, faults, dtype=jnp.float64)
    r = np.array(sim.readings)
    r[::7, 24] = np.nan  # a missing accelerometer now and then
    # A subset of candidates keeps the unrolled kernel's compile short.
    cands = [
        "thruster_5",
        "cmd_5",
        "temp_5",
        "thruster_3",
        "cmd_3",
        "dynamics_x",
        "integrator_x",
        "accel_x",
        "gps_x",
        "gps",
    ]
    a = diagnose(model, r, pfa=0.01, method="planned", chunk=128, candidates=cands)
    b = diagnose(model, r, pfa=0.01, method="vmap", chunk=128, candidates=cands)
    assert int(np.sum(a.detected)) > 150
    np.testing.assert_array_equal(a.suspects, b.suspects)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"readings": np.zeros((2, 4))}, r"readings must have shape \[batch, n_sensors=5\]"),
        ({"pfa": 1.5}, r"pfa must lie in \(0, 1\)"),
        ({"pfa": 0.0}, r"pfa must lie in \(0, 1\)"),
        ({"pfa": {"nowhere": 0.1}}, "Unknown node 'nowhere'"),
        ({"pfa": [0.1, 0.1]}, "pfa must be a scalar or one value per node"),
        ({"candidates": ["adder", "nope"]}, "Unknown candidate 'nope'"),
        ({"params": {"gainz": {"k": np.ones(1)}}}, "params names unknown component 'gainz'"),
        ({"params": {"gain_1": {"kk": np.ones(1)}}}, r"params\['gain_1'\] names 'kk'"),
        ({"params": {"gain_1": {"k": np.ones(3)}}}, r"params\['gain_1'\]\['k'\] must have shape"),
    ],
)
def test_bad_input_raises_before_tracing(kwargs, match):
    readings = kwargs.pop("readings", adder_gains_readings(10.0))
    with pytest.raises(ValueError, match=match):
        diagnose(adder_gains(), readings, **kwargs)


def test_test_objects_validate_their_parameters():
    with pytest.raises(ValueError, match="pfa must lie in"):
        ChiSquare(np.array([0.1, 1.0]))
    with pytest.raises(ValueError, match="threshold_value must be >= 0"):
        FixedThreshold(-1.0)


def test_user_function_component_in_a_diagnosis():
    sq = Function("square", ("x",), ("y",), lambda x: x**2)
    model = Model([sq], [Sensor("sx", "x", 0.01), Sensor("sy", "y", 0.04)]).build()
    d = diagnose(model, np.array([[2.0, 4.0], [2.0, 5.0]]), pfa=0.01)
    assert d.detected.tolist() == [False, True]
    assert d.suspect_names(1) == ["square", "sx", "sy"]
