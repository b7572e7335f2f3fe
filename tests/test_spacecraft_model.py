"""The spacecraft constraint model: structure and variances against SPEC §8's table."""

import jax.numpy as jnp
import numpy as np
import pytest

from scs_jax.apps.spacecraft.model import reading_columns, spacecraft_model
from scs_jax.apps.spacecraft.params import SpacecraftParams, force_directions
from scs_jax.model import Model, Sensor
from scs_jax.modes.one_pass import propagate


def nominal_readings(p: SpacecraftParams) -> np.ndarray:
    """Noise-free readings, all thrusters on, in SENSOR_ORDER."""
    d = np.asarray(force_directions(p))
    acc = p.thrust_nominal * d.sum(0) / p.mass
    pos = np.asarray(p.r0) + np.asarray(p.v0) * p.dt_vhm + acc * p.dt_vhm**2 / 2
    return np.concatenate([np.ones(11), np.full(11, p.temp_on), acc, pos])


def _messages(model, readings):
    vals = propagate(model, jnp.asarray(readings), jnp.zeros(model.n_objects, bool))
    out = {}
    for spec in model.relations:
        k = model.n_sensors + spec.id
        out[spec.label] = (float(vals.mean[k]), float(vals.variance[k]), bool(vals.valid[k]))
    return out


def test_structure_matches_fig_16():
    m = spacecraft_model()
    assert m.n_nodes == 11 + 19 + 11 + 3 + 3
    assert m.n_sensors == 28 and len(m.component_names) == 17
    assert sum(n.startswith("F") for n in m.node_names) == 19
    assert m.group_names == ("gps",)
    assert m.candidate_names[-1] == "gps" and len(m.candidate_names) == 17 + 28 + 1


@pytest.mark.parametrize("cmd_sd", [0.0, 0.05])
def test_variances_match_spec_table(cmd_sd):
    p = SpacecraftParams().replace(cmd_sd=cmd_sd)
    m = spacecraft_model(p)
    msg = _messages(m, nominal_readings(p))
    d = np.asarray(force_directions(p))
    fn, fs, dT = p.thrust_nominal, p.thrust_sd, p.temp_on - p.temp_off
    # Thruster 5 on y: cmd → F (Eq. 4.12) and cmd → T (Eq. 4.14).
    mean, var, ok = msg["thruster_5: c5 -> F5y"]
    assert ok and mean == pytest.approx(fn * d[4, 1])
    assert var == pytest.approx(cmd_sd**2 * (fn * d[4, 1]) ** 2 + (fs * d[4, 1]) ** 2, rel=1e-12)
    assert msg["thruster_5: c5 -> T5"][1] == pytest.approx(cmd_sd**2 * dT**2, abs=1e-12)
    # T → cmd (Eq. 4.18), from the temperature sensor.
    assert msg["thruster_5: T5 -> c5"][1] == pytest.approx(p.temp_sd**2 / dT**2, rel=1e-12)
    # F → cmd never fires: force nodes have no sensor and dynamics have no reverse (§10.10).
    assert not msg["thruster_5: F5y -> c5"][2]
    # Dynamics (Eqs. 4.19–4.21): (Σ σ_Fi² + σ_env²) / m².
    sig_f = sum(cmd_sd**2 * (fn * d[i, 1]) ** 2 + (fs * d[i, 1]) ** 2 for i in range(3, 11))
    mean, var, _ = msg["dynamics_y: " + ", ".join(f"F{i}y" for i in range(4, 12)) + " -> ay"]
    assert mean == pytest.approx(0.0, abs=1e-12)
    assert var == pytest.approx((sig_f + p.env_force_sd**2) / p.mass**2, rel=1e-12)
    # Integrator forward from the accelerometer, reverse from GPS (Eqs. 4.22–4.26).
    h = p.dt_vhm**2 / 2
    assert msg["integrator_x: ax -> rx"][1] == pytest.approx(p.accel_sd**2 * h**2, rel=1e-12)
    assert msg["integrator_x: rx -> ax"][1] == pytest.approx(p.gps_sd**2 / h**2, rel=1e-12)


def test_force_to_command_reverse_variance_eq_4_16():
    """Where a force node is sensed, F → cmd carries σ_F²/(Fnom d)² + (Fstd/Fnom)²."""
    p = SpacecraftParams()
    full = spacecraft_model(p)
    thr = full.components[full.component_names.index("thruster_5")]
    m = Model([thr], [Sensor("f5y", "F5y", 7.0), Sensor("cmd", "c5", 0.0)]).build()
    fval = float(p.thrust_nominal * np.asarray(force_directions(p))[4, 1])
    msg = _messages(m, np.array([fval, 1.0]))
    dk = float(thr.d[0])
    mean, var, ok = msg["thruster_5: F5y -> c5"]
    assert ok and mean == pytest.approx(1.0)
    expected = 49.0 / (p.thrust_nominal * dk) ** 2 + (p.thrust_sd / p.thrust_nominal) ** 2
    assert var == pytest.approx(expected, rel=1e-12)


def test_nominal_noise_free_readings_are_consistent_everywhere():
    p = SpacecraftParams()
    m = spacecraft_model(p)
    from scs_jax.diagnosis import diagnose

    d = diagnose(m, nominal_readings(p)[None], pfa=0.001)
    assert not bool(d.detected[0])
    np.testing.assert_allclose(d.nodes.statistic, 0.0, atol=1e-12)


def test_variants_fig17_fig18_and_redundant():
    p = SpacecraftParams()
    no_t = spacecraft_model(p, temperature_sensors=False)
    assert no_t.n_nodes == 47 - 11 and no_t.n_sensors == 17
    assert list(reading_columns(no_t)) == list(range(11)) + list(range(22, 28))
    unsplit = spacecraft_model(p, split_dynamics=False)
    assert "integrator_x" not in unsplit.component_names and unsplit.n_nodes == 47
    red = spacecraft_model(p.replace(redundant_accel=True))
    assert red.n_sensors == 31 and red.sensor_names[-3:] == ("accel2_x", "accel2_y", "accel2_z")
    assert float(red.sensor_sigma[-1]) == pytest.approx(p.accel2_sd)
