"""Spacecraft simulator (thesis §4.2): statistics, faults, keys, validation.

Monte Carlo checks use fixed keys and N = 20,000 trials. Tolerances are 4 standard
errors: for a mean, 4 σ / √N; for a standard deviation, 4 σ / √(2N) (≈ 2.8 %).

Expected values by hand from Tables 1-2 (m = 10,000 kg, Fnom = 216 N, Fstd = 10 N,
σ_env = 1 N). Force on the vehicle is -F · dir:
  x: thruster 1 (dir -x) pushes +x, thrusters 2 and 3 (dir +x) push -x
     -> mean (216 - 2 · 216) / m = -0.0216 m/s²; true sd √(3 · 10² + 1²) / m.
  y, z: thrusters 4-11 each have |d_k| = 1/√2 and the eight cancel on both axes
     -> mean 0; true sd √(8 · (10/√2)² + 1²) / m = √401 / m.
An accelerometer adds σ_accel = 0.00212 in quadrature.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from scs_jax._testing import simulator
from scs_jax.apps.spacecraft import (
    LN200_ACCEL_SD,
    LN200_RW,
    MIMU_ACCEL_SD,
    MIMU_RW,
    REDUNDANT_SENSOR_ORDER,
    SENSOR_ORDER,
    Faults,
    SpacecraftParams,
    axes_of,
    concat,
    faulty_objects,
    force_directions,
    group_bias,
    no_fault,
    sensor_bias,
    sensor_names,
    simulate,
    simulate_keys,
    thruster_stuck_off,
    thruster_stuck_on,
)

_simulate_batch = simulator._simulate_batch

N = 20_000
M = 10_000.0
TRUE_SD = {"x": math.sqrt(3 * 10**2 + 1) / M, "y": math.sqrt(401) / M, "z": math.sqrt(401) / M}
MEAN_A = {"x": -216 / M, "y": 0.0, "z": 0.0}
R0 = (1.0, -2.0, 3.0)
V0 = (0.5, -0.25, 0.1)


def assert_mean_sd(x, mean, sd):
    x = np.asarray(x, dtype=np.float64)
    assert abs(x.mean() - mean) < 4 * sd / math.sqrt(x.size), (x.mean(), mean)
    if sd == 0:
        assert x.std() == 0
    else:
        assert abs(x.std() / sd - 1) < 4 / math.sqrt(2 * x.size), (x.std(), sd)


@pytest.fixture(scope="module")
def params():
    return SpacecraftParams(r0=R0, v0=V0)


@pytest.fixture(scope="module")
def nominal(params):
    return simulate(params, jax.random.key(0), N)


def test_tables_and_geometry():
    p = SpacecraftParams()
    assert (p.thrust_nominal, p.thrust_sd, p.env_force_sd, p.mass) == (216, 10, 1, 10_000)
    assert (p.gps_sd, p.temp_off, p.temp_on, p.temp_sd, p.cmd_sd) == (1.2, 300, 400, 5, 0)
    assert (p.dt_vhm, p.dt_sim, p.n_substeps) == (1.0, 0.01, 100)
    # Eq. 4.27: σ = RW · √200, rounded in Tables 2 and 4.4.1 to 0.00212 and 0.00693
    assert (MIMU_RW, LN200_RW) == (0.00015, 0.00049)
    assert round(MIMU_ACCEL_SD, 5) == p.accel_sd == 0.00212
    assert round(LN200_ACCEL_SD, 5) == p.accel2_sd == 0.00693
    d = np.asarray(force_directions(p))
    np.testing.assert_array_equal(d, -p.thruster_directions)
    np.testing.assert_allclose(216 * d.sum(axis=0), [-216, 0, 0], atol=1e-12)
    assert axes_of(p) == ((0,),) * 3 + ((1, 2),) * 8
    assert sum(len(a) for a in axes_of(p)) == 19
    assert sensor_names(p) == SENSOR_ORDER and len(SENSOR_ORDER) == 28
    assert SENSOR_ORDER[:2] == ("cmd_1", "cmd_2") and SENSOR_ORDER[11] == "temp_1"
    assert SENSOR_ORDER[22:] == ("accel_x", "accel_y", "accel_z", "gps_x", "gps_y", "gps_z")
    assert REDUNDANT_SENSOR_ORDER[28:] == ("accel2_x", "accel2_y", "accel2_z")


def test_acceleration_statistics(nominal):
    assert nominal.readings.shape == (N, 28) and nominal.readings.dtype == jnp.float32
    for k, axis in enumerate("xyz"):
        assert_mean_sd(nominal.acceleration[:, k], MEAN_A[axis], TRUE_SD[axis])
        sd = math.hypot(TRUE_SD[axis], 0.00212)
        assert_mean_sd(nominal.reading(f"accel_{axis}"), MEAN_A[axis], sd)


def test_temperature_and_command_readings(params):
    cmd = np.ones(11)
    cmd[[2, 6]] = 0.0  # thrusters 3 and 7 commanded off
    r = simulate(params, jax.random.key(1), N, commands=cmd)
    for i in range(11):
        assert_mean_sd(r.reading(f"temp_{i + 1}"), 300.0 if i in (2, 6) else 400.0, 5.0)
        np.testing.assert_array_equal(r.reading(f"cmd_{i + 1}"), cmd[i])  # σ_cmd = 0: exact
    noisy = simulate(params.replace(cmd_sd=0.1), jax.random.key(1), N, commands=cmd)
    assert_mean_sd(noisy.reading("cmd_1"), 1.0, 0.1)


def test_position_follows_the_kinematics(params, nominal):
    # Forces held over the step, so Eq. 4.7 at 0.01 s is exact: r = r0 + v0 T + a T²/2.
    a = np.asarray(nominal.acceleration, dtype=np.float64)
    np.testing.assert_allclose(nominal.position, np.add(R0, V0) + a / 2, rtol=0, atol=5e-5)
    np.testing.assert_allclose(nominal.velocity, np.add(V0, a), rtol=0, atol=5e-6)
    for k, axis in enumerate("xyz"):
        mean = R0[k] + V0[k] + MEAN_A[axis] / 2
        assert_mean_sd(nominal.reading(f"gps_{axis}"), mean, math.hypot(1.2, TRUE_SD[axis] / 2))


def test_position_float64_exact_to_rounding(params):
    r = simulate(params, jax.random.key(2), N, dtype=jnp.float64)
    assert r.readings.dtype == jnp.float64
    a = np.asarray(r.acceleration)
    np.testing.assert_allclose(r.position, np.add(R0, V0) + a / 2, rtol=0, atol=1e-12)


def test_forces_redrawn_per_substep(params):
    # a_j iid per substep j = 0..99, h = 0.01: r - r0 - v0 T = Σ_j a_j h² (99 - j + 1/2),
    # so sd = sd_a h² √(Σ_j (j + 1/2)²) = sd_a h² √(n³/3 - n/12) with n = 100.
    r = simulate(params.replace(redraw_forces_per_substep=True), jax.random.key(3), N)
    shift = math.sqrt(100**3 / 3 - 100 / 12) * 1e-4
    for k, axis in enumerate("xyz"):
        dr = np.asarray(r.position[:, k], dtype=np.float64) - R0[k] - V0[k]
        assert_mean_sd(dr, MEAN_A[axis] / 2, TRUE_SD[axis] * shift)
        assert_mean_sd(r.acceleration[:, k], MEAN_A[axis], TRUE_SD[axis])


@pytest.mark.parametrize("off_noise", [False, True])
def test_off_thruster_noise(params, off_noise):
    p = params.replace(off_thruster_noise=off_noise)
    r = simulate(p, jax.random.key(4), N, commands=np.zeros(11))
    if off_noise:
        assert_mean_sd(r.thrust[:, 0], 0.0, 10.0)
        assert_mean_sd(r.acceleration[:, 0], 0.0, math.sqrt(301) / M)
    else:
        np.testing.assert_array_equal(r.thrust, 0.0)
        assert_mean_sd(r.acceleration[:, 0], 0.0, 1 / M)
    assert_mean_sd(r.reading("temp_1"), 300.0, 5.0)


def test_stuck_off(params):
    r = simulate(params, jax.random.key(5), N, thruster_stuck_off(N, 5))
    np.testing.assert_array_equal(r.thrust[:, 4], 0.0)
    np.testing.assert_array_equal(r.thruster_force[:, 4], 0.0)
    np.testing.assert_array_equal(r.reading("cmd_5"), 1.0)
    assert_mean_sd(r.reading("temp_5"), 300.0, 5.0)
    assert_mean_sd(r.reading("temp_4"), 400.0, 5.0)
    # Thruster 5's force, -216 (0, 1/√2, -1/√2), is missing from the sum.
    h = 216 / math.sqrt(2) / M
    sd_yz = math.sqrt(7 * 50 + 1) / M
    assert_mean_sd(r.acceleration[:, 0], MEAN_A["x"], TRUE_SD["x"])
    assert_mean_sd(r.acceleration[:, 1], h, sd_yz)
    assert_mean_sd(r.acceleration[:, 2], -h, sd_yz)


def test_stuck_on_with_thruster_commanded_off(params):
    f = thruster_stuck_on(N, "thruster_5")
    np.testing.assert_array_equal(f.commands[:, 4], 0.0)
    r = simulate(params, jax.random.key(6), N, f)
    np.testing.assert_array_equal(r.on[:, 4], 1.0)
    np.testing.assert_array_equal(r.reading("cmd_5"), 0.0)
    assert_mean_sd(r.thrust[:, 4], 216.0, 10.0)
    assert_mean_sd(r.reading("temp_5"), 400.0, 5.0)
    for k, axis in enumerate("xyz"):  # it fires, so the forces balance as with all ON
        assert_mean_sd(r.acceleration[:, k], MEAN_A[axis], TRUE_SD[axis])


def test_sensor_bias_adds_exactly_the_bias(params, nominal):
    keys = jax.random.split(jax.random.key(0), N)  # the keys of `nominal`
    biased = simulate_keys(params, keys, sensor_bias(N, "accel_x", 9 * 0.00212))
    j = SENSOR_ORDER.index("accel_x")
    expected = nominal.readings.at[:, j].add(jnp.float32(9 * 0.00212))
    np.testing.assert_array_equal(biased.readings, expected)
    gps = simulate_keys(params, keys, group_bias(N, ("gps_x", "gps_y", "gps_z"), 10.0))
    np.testing.assert_array_equal(gps.readings[:, 25:], nominal.readings[:, 25:] + 10.0)
    np.testing.assert_array_equal(gps.readings[:, :25], nominal.readings[:, :25])
    np.testing.assert_array_equal(gps.position, nominal.position)


def test_chunked_equals_unchunked_bit_for_bit(params):
    n = N // 4
    faults = concat(
        no_fault(n), thruster_stuck_off(n, 5), thruster_stuck_on(n, 9), sensor_bias(n, "gps_y", 5.0)
    )
    key = jax.random.key(8)
    whole = simulate(params, key, N, faults)
    keys = jax.random.split(key, N)
    for a in range(0, N, n):
        part = jax.tree.map(lambda x, a=a: x[a : a + n], faults)
        chunk = simulate_keys(params, keys[a : a + n], part)
        for got, want in zip(jax.tree.leaves(chunk), jax.tree.leaves(whole), strict=True):
            np.testing.assert_array_equal(got, want[a : a + n])
    raw = simulate_keys(params, jax.random.key_data(keys), faults)  # [n, 2] uint32 keys
    for got, want in zip(jax.tree.leaves(raw), jax.tree.leaves(whole), strict=True):
        np.testing.assert_array_equal(got, want)


def test_redundant_accelerometers(params):
    keys = jax.random.split(jax.random.key(9), N)
    p = params.replace(redundant_accel=True)
    r = simulate_keys(p, keys)
    assert r.sensor_names == REDUNDANT_SENSOR_ORDER and r.readings.shape == (N, 31)
    base = simulate_keys(params, keys)
    np.testing.assert_array_equal(r.readings[:, :28], base.readings)  # same other readings
    for axis in "xyz":
        assert_mean_sd(
            r.reading(f"accel2_{axis}"), MEAN_A[axis], math.hypot(TRUE_SD[axis], 0.00693)
        )
        diff = r.reading(f"accel2_{axis}") - r.reading(f"accel_{axis}")
        assert_mean_sd(diff, 0.0, math.hypot(0.00212, 0.00693))
    f = sensor_bias(N, "accel2_x", 1.0, sensors=sensor_names(p))
    np.testing.assert_array_equal(simulate_keys(p, keys, f).readings[:, 28], r.readings[:, 28] + 1)


def test_no_recompile_for_new_parameter_values(params):
    simulate(params, jax.random.key(10), N)
    size = _simulate_batch._cache_size()
    other = params.replace(temp_sd=2.0, env_force_sd=10.0, r0=(5.0, 5.0, 5.0))
    simulate(other, jax.random.key(11), N, commands=np.zeros(11))
    assert _simulate_batch._cache_size() == size


def test_faulty_objects():
    f = concat(no_fault(1), thruster_stuck_on(1, 3), group_bias(1, ("gps_x", "gps_z"), (1.0, 2.0)))
    assert faulty_objects(f) == [(), ("thruster_3",), ("gps_x", "gps_z")]
    np.testing.assert_array_equal(f.sensor_bias[2, [25, 27]], [1.0, 2.0])


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"thrust_sd": -1.0}, "thrust_sd"),
        ({"gps_sd": float("nan")}, "gps_sd"),
        ({"accel_sd": np.ones(3)}, "accel_sd"),
        ({"cmd_sd": "small"}, "cmd_sd"),
        ({"mass": 0.0}, "mass"),
        ({"thruster_directions": np.ones((10, 3))}, "thruster_directions"),
        ({"thruster_directions": np.tile([0.0, 0.7, 0.7], (11, 1))}, "thruster_directions"),
        ({"thruster_locations": np.full((11, 3), np.inf)}, "thruster_locations"),
        ({"r0": (0.0, 0.0)}, "r0"),
        ({"dt_sim": 0.03}, "dt_sim"),
        ({"off_thruster_noise": 1}, "off_thruster_noise"),
        ({"thrust_nominl": 200.0}, "thrust_nominl"),
    ],
)
def test_replace_validation_names_the_field(changes, field):
    with pytest.raises(ValueError, match=rf"\b{field}\b"):
        SpacecraftParams().replace(**changes)


def test_table1_directions_as_printed_are_accepted():
    printed = np.where(np.abs(SpacecraftParams().thruster_directions) < 0.9, 0.707, 1.0)
    printed *= np.sign(SpacecraftParams().thruster_directions)
    assert (
        SpacecraftParams().replace(thruster_directions=printed).thruster_directions[4, 1] == 0.707
    )


def test_fault_and_simulate_errors(params):
    with pytest.raises(ValueError, match="1-based, 1..11"):
        thruster_stuck_off(10, 0)
    with pytest.raises(ValueError, match="'thruster_12'"):
        thruster_stuck_on(10, "thruster_12")
    with pytest.raises(ValueError, match="'accel_w'"):
        sensor_bias(10, "accel_w", 1.0)
    with pytest.raises(ValueError, match="both stuck on and stuck off"):
        f = thruster_stuck_off(2, 1)
        Faults(f.stuck_off, f.stuck_off, f.sensor_bias, f.commands)
    with pytest.raises(ValueError, match="sensors=sensor_names"):
        simulate(params.replace(redundant_accel=True), jax.random.key(0), 10, no_fault(10))
    with pytest.raises(ValueError, match="10 trials but 20 keys"):
        simulate(params, jax.random.key(0), 20, no_fault(10))
    with pytest.raises(ValueError, match="commands must have shape"):
        simulate(params, jax.random.key(0), 20, commands=np.ones(10))
    with pytest.raises(ValueError, match="float32 or float64"):
        simulate(params, jax.random.key(0), 20, dtype=jnp.int32)
