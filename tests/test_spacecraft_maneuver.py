"""Multi-step maneuvers (`scs_jax.apps.spacecraft.maneuver`): oracles and validation.

Oracles: `simulate_trial` / `simulate_keys` for each step (bit for bit), kinematics by
hand for a noise-free all-ON maneuver (a = (216 - 2 · 216) / 10,000 = -0.0216 m/s² on
x, 0 on y and z: thrusters 4-11 cancel), fault biases and activity patterns by hand.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from scs_jax._testing import maneuver
from scs_jax.apps.spacecraft import (
    Faults,
    SpacecraftParams,
    sensor_names,
    simulate_keys,
    simulate_trial,
)
from scs_jax.apps.spacecraft.maneuver import (
    FAULT_KINDS,
    TimeFaults,
    bias,
    concat,
    drift,
    firing_schedule,
    intermittent,
    intermittent_stuck_off,
    no_fault,
    simulate_maneuver,
    stuck_off,
    stuck_on,
)

R0 = (1.0, -2.0, 3.0)
V0 = (0.5, -0.25, 0.1)
T = 8
RATE = 0.003  # accel_x drift, m/s² per step
F64 = np.float64


@pytest.fixture(scope="module")
def params():
    return SpacecraftParams(r0=R0, v0=V0)


@pytest.fixture(scope="module")
def faults():
    """B = 7: two healthy, then drift, intermittent bias, stuck off, stuck on, bias."""
    return concat(
        no_fault(2),
        drift(1, "accel_x", RATE, onset=3),
        intermittent(1, "gps_y", 10.0, onset=2, on_steps=2, off_steps=3),
        stuck_off(1, 5, onset=3),
        stuck_on(1, "thruster_4", onset=2),
        bias(1, "temp_3", 20.0, onset=4),
    )


@pytest.fixture(scope="module")
def key():
    return jax.random.key(7)


@pytest.fixture(scope="module")
def run(params, faults, key):
    return simulate_maneuver(params, key, faults, firing_schedule(T), dtype=F64)


@pytest.fixture(scope="module")
def run32(params, faults, key):
    return simulate_maneuver(params, key, faults, firing_schedule(T))


@pytest.fixture(scope="module")
def healthy(params, key):
    return simulate_maneuver(params, key, no_fault(7), firing_schedule(T), dtype=F64)


def assert_equal(x, y):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def step_faults(faults, t, n_sensors, dtype=np.float32):
    """The single-step faults of step t, by hand from each trajectory's description
    (the drift's ramp rate · (t - onset + 1) computed in `dtype`)."""
    act = faults.active(t + 1)[:, t]
    off = np.zeros((faults.n_trials, 11), bool)
    on = np.zeros((faults.n_trials, 11), bool)
    sensor_bias = np.zeros((faults.n_trials, n_sensors), dtype)
    for b in np.flatnonzero(act):
        kind, i, j = faults.kind_name(b), faults.thruster[b], faults.sensor[b]
        if kind == "stuck_on":
            on[b, i] = True
        elif i >= 0:
            off[b, i] = True
        elif kind == "drift":
            sensor_bias[b, j] = dtype(faults.size[b]) * dtype(t - faults.onset[b] + 1)
        else:
            sensor_bias[b, j] = faults.size[b]
    return off, on, sensor_bias


def test_one_step_equals_simulate_trial(params, key):
    f = concat(
        no_fault(2),
        stuck_off(1, 5, 0),
        bias(1, "accel_y", 0.3, 0),
        stuck_on(1, 2, 0),
        drift(1, "gps_x", 2.0, onset=0),
    )
    cmd = firing_schedule(1, pattern="random", seed=3)
    r = simulate_maneuver(params, key, f, cmd)
    keys0 = jax.vmap(jax.random.fold_in, in_axes=(0, None))(jax.random.split(key, 6), 0)
    off, on, sensor_bias = step_faults(f, 0, 28)
    ref = simulate_keys(params, keys0, Faults(off, on, sensor_bias, np.tile(cmd, (6, 1))))
    assert r.readings.shape == (6, 1, 28) and r.readings.dtype == jnp.float32
    for name in ("readings", "position", "velocity", "acceleration", "on"):
        assert_equal(getattr(r, name)[:, 0], getattr(ref, name))


@functools.partial(jax.jit, static_argnames=("dtype",))
def _trials(params, keys, cmd, off, on, sensor_bias, r0, v0, dtype):
    trial = functools.partial(simulate_trial, params, dtype=dtype)
    return jax.vmap(lambda k, c, f, n, s, r, v: trial(k, c, f, n, s, r0=r, v0=v))(
        keys, cmd, off, on, sensor_bias, r0, v0
    )


def test_steps_continue_from_the_previous_truth(params, faults, key, run32):
    """Bit for bit in float32. (In float64 XLA's CPU code for the scan body may differ
    from a single step's by one ulp in the acceleration.)"""
    run = run32
    keys = jax.random.split(key, faults.n_trials)
    cmd = firing_schedule(T)
    for t in (1, 2, 3, 5, 7):
        keys_t = jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys, t)
        off, on, sensor_bias = step_faults(faults, t, 28)
        ref = _trials(
            params,
            keys_t,
            jnp.asarray(np.tile(cmd[t], (7, 1)), jnp.float32),
            off,
            on,
            sensor_bias,
            run.position[:, t - 1],
            run.velocity[:, t - 1],
            np.dtype(np.float32),
        )
        for name in ("readings", "position", "velocity", "acceleration", "on"):
            assert_equal(getattr(run, name)[:, t], getattr(ref, name))


def test_noise_free_all_on_kinematics(params):
    quiet = params.replace(thrust_sd=0.0, env_force_sd=0.0, accel_sd=0.0, gps_sd=0.0, temp_sd=0.0)
    r = simulate_maneuver(
        quiet,
        jax.random.key(0),
        no_fault(7),
        firing_schedule(T, pattern="all_on"),
        fix_sd=(0.0, 0.0),
        dtype=F64,
    )
    a = np.array([-0.0216, 0.0, 0.0])
    t = np.arange(1, T + 1)[:, None]  # end of step k is time k + 1 (dt_vhm = 1 s)
    pos = np.asarray(R0) + np.asarray(V0) * t + a * t**2 / 2
    vel = np.asarray(V0) + a * t
    for b in range(7):
        np.testing.assert_allclose(r.position[b], pos, rtol=0, atol=1e-11)
        np.testing.assert_allclose(r.velocity[b], vel, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.acceleration[b], np.tile(a, (T, 1)), rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.reading("gps_z"), r.position[..., 2], rtol=0, atol=0)
    assert_equal(r.fix, np.concatenate([r.position, r.velocity], axis=-1))
    assert_equal(r.on, np.ones((7, T, 11)))


def test_sensor_faults_by_hand(run, healthy):
    diff = np.asarray(run.readings - healthy.readings)  # same keys; faults differ
    names = sensor_names(SpacecraftParams())
    t = np.arange(T)
    expected = {
        2: ("accel_x", np.where(t >= 3, RATE * (t - 3 + 1), 0.0)),  # 0, 0, 0, r, 2r, ..
        3: ("gps_y", 10.0 * np.array([0, 0, 1, 1, 0, 0, 0, 1])),  # on 2, off 3 from 2
        6: ("temp_3", np.where(t >= 4, 20.0, 0.0)),
    }
    assert_equal(diff[:2], 0.0)
    for b, (name, bias_t) in expected.items():
        j = names.index(name)
        np.testing.assert_allclose(diff[b, :, j], bias_t, rtol=0, atol=1e-12)
        assert_equal(np.delete(diff[b], j, axis=1), 0.0)
        assert_equal(run.position[b], healthy.position[b])  # no feedback into the truth


def test_active_patterns_and_stuck_valves(run32, faults):
    run = run32
    assert_equal(run.active, faults.active(T))
    assert_equal(run.onset, [-1, -1, 3, 2, 3, 2, 4])
    assert_equal(faults.active(T)[3], [0, 0, 1, 1, 0, 0, 0, 1])
    assert_equal(faults.active(T)[2], [0, 0, 0, 1, 1, 1, 1, 1])
    assert_equal(faults.active(T)[:2], False)
    cmd = np.asarray(run.commands)
    on = np.asarray(run.on)
    # stuck off (thruster_5, index 4) from step 3; "cycle" commands it ON at even steps
    assert cmd[4, 3:, 4].any() and (cmd[4, 3:, 4] == 0).any()
    assert_equal(on[4, :3, 4], cmd[4, :3, 4])
    assert_equal(on[4, 3:, 4], 0.0)
    # stuck on (thruster_4, index 3) from step 2
    assert_equal(on[5, :2, 3], cmd[5, :2, 3])
    assert_equal(on[5, 2:, 3], 1.0)
    assert_equal(np.delete(on[4:6], (3, 4), axis=2), np.delete(cmd[4:6], (3, 4), axis=2))
    # stuck thrusters show on their temperature sensors
    temp_5 = np.asarray(run.reading("temp_5"))[4]
    assert np.all(temp_5[3:] < 350.0)
    names = [faults.faulty_object(b) for b in range(7)]
    assert names == [None, None, "accel_x", "gps_y", "thruster_5", "thruster_4", "temp_3"]
    assert [faults.kind_name(b) for b in range(7)] == [
        "none",
        "none",
        "drift",
        "intermittent",
        "stuck_off",
        "stuck_on",
        "bias",
    ]


def test_intermittent_stuck_off_and_late_onset():
    f = concat(
        intermittent_stuck_off(2, "thruster_1", 1, 1, 2), stuck_on(1, 3, onset=50), no_fault(4)
    )
    assert_equal(f.active(8)[:3], [[0, 1, 0, 0, 1, 0, 0, 1]] * 2 + [[0] * 8])
    assert f.faulty_object(0) == "thruster_1" and f.kind_name(0) == "intermittent"
    r = simulate_maneuver(
        SpacecraftParams(), jax.random.key(1), f, firing_schedule(8, pattern="all_on")
    )
    assert_equal(r.on[0, :, 0], [1, 0, 1, 1, 0, 1, 1, 0])
    assert_equal(r.on[2], 1.0)  # onset 50 >= T: never starts within the maneuver
    assert_equal(r.active[2], False)


def test_random_onsets():
    a = stuck_off(500, 5, (3, 7), seed=11)
    assert isinstance(a, TimeFaults) and a.n_trials == 500
    assert a.onset.min() >= 3 and a.onset.max() <= 6
    assert set(a.onset.tolist()) == {3, 4, 5, 6}
    assert_equal(stuck_off(500, 5, (3, 7), seed=11).onset, a.onset)
    assert not np.array_equal(stuck_off(500, 5, (3, 7), seed=12).onset, a.onset)
    assert_equal(bias(3, "gps_x", 1.0, [0, 4, 9]).onset, [0, 4, 9])


def test_fix_noise_is_a_separate_stream(params, faults, key, run):
    other = simulate_maneuver(params, key, faults, firing_schedule(T), fix_sd=(2.0, 0.5), dtype=F64)
    assert_equal(other.readings, run.readings)
    truth = np.concatenate([run.position, run.velocity], axis=-1)
    z = (np.asarray(run.fix) - truth) / np.repeat([0.1, 0.001], 3)
    z_other = (np.asarray(other.fix) - truth) / np.repeat([2.0, 0.5], 3)
    np.testing.assert_allclose(z_other, z, rtol=1e-6, atol=1e-6)
    assert 0.5 < z.std() < 1.5


def test_per_trajectory_commands_and_no_recompile(params, faults, key, run):
    size = maneuver._simulate_batch._cache_size()
    cmd = np.tile(firing_schedule(T), (7, 1, 1))
    cmd[0] = firing_schedule(T, pattern="random", seed=5)
    r = simulate_maneuver(
        params.replace(gps_sd=3.0), jax.random.key(2), no_fault(7), cmd, dtype=F64
    )
    assert maneuver._simulate_batch._cache_size() == size
    assert_equal(r.commands, cmd)
    assert r.fix.shape == (7, T, 6) and r.active.dtype == jnp.bool_


def test_scan_not_a_python_loop(params, faults):
    """The traced program's size does not grow with T (one scan over steps)."""

    def n_eqns(n_steps):
        fault = tuple(
            jnp.asarray(getattr(faults, k)[:1], jnp.int32)
            for k in ("kind", "thruster", "sensor", "onset")
        )
        fault += (jnp.zeros(1), jnp.ones(1, jnp.int32), jnp.zeros(1, jnp.int32))
        jaxpr = jax.make_jaxpr(functools.partial(maneuver._simulate_batch, dtype=np.dtype(F64)))(
            params,
            jax.random.split(jax.random.key(0), 1),
            jnp.ones((1, n_steps, 11)),
            fault,
            jnp.zeros(2),
        )
        (inner,) = [e.params["jaxpr"] for e in jaxpr.jaxpr.eqns if "jaxpr" in e.params]
        return len(inner.jaxpr.eqns)

    assert n_eqns(2) == n_eqns(40)


def test_firing_schedules():
    c = firing_schedule(4)
    assert c.shape == (4, 11) and set(np.unique(c)) == {0.0, 1.0}
    assert np.all(c[:2].max(axis=0) == 1) and np.all(c[:2].min(axis=0) == 0)
    assert_equal(firing_schedule(3, pattern="all_on"), np.ones((3, 11)))
    r = firing_schedule(2000, pattern="random", seed=4, p_on=0.3)
    assert abs(r.mean() - 0.3) < 4 * np.sqrt(0.3 * 0.7 / r.size)
    assert_equal(firing_schedule(2000, pattern="random", seed=4, p_on=0.3), r)


def _with_onset(onset):
    return dataclasses.replace(no_fault(2), onset=onset)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: bias(2, "gps_w", 1.0, 0), "Unknown sensor 'gps_w'"),
        (lambda: stuck_off(2, "thruster_12", 0), "Unknown thruster 'thruster_12'"),
        (lambda: stuck_on(2, 0, 0), "1-based"),
        (lambda: intermittent(2, "gps_x", 1.0, 0, 2, -1), "off_steps must be an int >= 0"),
        (lambda: intermittent(2, "gps_x", 1.0, 0, 0, 1), "on_steps must be an int >= 1"),
        (lambda: drift(2, "gps_x", float("nan"), 0), "rate must be finite"),
        (lambda: stuck_off(2, 5, (4, 2)), r"0 <= lo < hi"),
        (lambda: stuck_off(2, 5, -1), "onset is a step >= 0"),
        (lambda: stuck_off(2, 5, [1, 2, 3]), "onset must be an int"),
        (lambda: stuck_off(2, 5, 1, seed=3), "seed is used only with a random onset"),
        (lambda: concat(), "at least one"),
        (lambda: concat(no_fault(1), no_fault(1, sensors=("gps_x",))), "same sensor order"),
        (lambda: firing_schedule(0), "n_steps must be an int >= 1"),
        (lambda: firing_schedule(3, pattern="zigzag"), "Unknown pattern 'zigzag'"),
        (lambda: firing_schedule(3, pattern="random", p_on=1.5), r"p_on must be .* \[0, 1\]"),
        (lambda: no_fault(2).active(-1), "n_steps must be an int >= 0"),
        (
            lambda: _with_onset(np.zeros(2, int)),
            "TimeFaults.onset must be -1 for none, else >= 0; trajectory 0 has 0",
        ),
        (
            lambda: _with_onset(np.full(2, -1.0)),
            "TimeFaults.onset must hold integer values; got float64",
        ),
    ],
)
def test_bad_fault_input(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_bad_simulate_input(params):
    f = no_fault(2)
    cmd = firing_schedule(3)
    k = jax.random.key(0)
    with pytest.raises(ValueError, match=r"commands must have shape \(T, 11\)"):
        simulate_maneuver(params, k, f, cmd[:, :5])
    with pytest.raises(ValueError, match="commands hold 3 trajectories but faults hold 2"):
        simulate_maneuver(params, k, f, np.ones((3, 3, 11)))
    with pytest.raises(ValueError, match="fix_sd must be two finite numbers >= 0"):
        simulate_maneuver(params, k, f, cmd, fix_sd=(-1.0, 0.0))
    with pytest.raises(ValueError, match="sensors=sensor_names"):
        simulate_maneuver(params.replace(redundant_accel=True), k, f, cmd)
    with pytest.raises(ValueError, match="key must be one PRNG key"):
        simulate_maneuver(params, jax.random.split(k, 2), f, cmd)
    with pytest.raises(ValueError, match="dtype must be float32 or float64"):
        simulate_maneuver(params, k, f, cmd, dtype=jnp.int32)
    assert FAULT_KINDS[0] == "none"
