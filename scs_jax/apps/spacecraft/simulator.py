"""3-DOF spacecraft simulator for one VHM step (thesis §4.2, Eqs. 4.1-4.10), in JAX.

    params = SpacecraftParams()
    result = simulate(params, jax.random.key(0), 20_000)       # all thrusters ON
    result.readings                                            # [20000, 28]
    result.reading("accel_x")                                  # [20000]

One trial, given commands `cmd` [11] and the faults of that trial:

    on_i     = 1 if stuck on, 0 if stuck off, else cmd_i        (actual valve state)
    F_i      = on_i · N(Fnom, Fstd²)                              (4.1)
               (`off_thruster_noise`: an OFF thruster still gets N(0, Fstd²))
    F_vec_i  = -F_i · dir_i                                       (4.2, see params)
    F        = Σ_i F_vec_i + N(0, σ_env² I)                       (4.3, 4.4)
    a        = F / m                                              (4.5)
    v       += a · h,  r += v · h + a · h² / 2                    (4.6, 4.7)

integrated at h = `dt_sim` (0.01 s) over one VHM step of `dt_vhm` (1 s): 100 substeps.

Forces are drawn once per VHM step and held over its substeps (default). The thesis
draws one thrust per command (Eq. 4.1) and commands change at 1 Hz, and its constraint
model integrates one acceleration per step (Eq. 4.24). With a constant acceleration
Eq. 4.7 is exact, so at the end of the step r = r0 + v0·T + a·T²/2 and v = v0 + a·T
(T = dt_vhm) up to rounding; the accelerometer reads that a. With
`redraw_forces_per_substep=True` thrust and environmental force are redrawn at every
substep: the truth returned (forces, acceleration) is the last substep's, and the
position averages the substeps' accelerations.

Sensors (truth + white noise, Eqs. 4.8-4.10), in `sensor_names(params)` order:

    cmd_i    = cmd_i + N(0, σ_cmd²)                               (σ_cmd = 0: exact)
    temp_i   = Toff + (Ton - Toff) · on_i + N(0, σ_T²)            (4.10)
    accel_k  = a_k + N(0, σ_accel²)                               (4.8)
    gps_k    = r_k + N(0, σ_gps²)                                 (4.9)
    accel2_k = a_k + N(0, σ_accel2²)                              (`redundant_accel`)

then `Faults.sensor_bias` is added. The command read-back reads the *command*, the
temperature the *actual* state, so stuck valves show as cmd/temperature disagreement.

Randomness: trial t uses only its own key (`jax.random.split(key, n)[t]` in
`simulate`), so chunked simulation with the corresponding keys is bit-identical to
one call. Each trial makes one standard-normal draw, laid out as 14 force values
(thrust_1..11, env_x..z) per force draw (1, or `n_substeps` when redrawing), then 31
sensor noises (cmd 11, temp 11, accel 3, gps 3, accel2 3). The accel2 noise is drawn
even without `redundant_accel`, so that option leaves the other readings unchanged.
(One draw rather than a split per quantity: every threefry call is compiled anew.)
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .faults import Faults, no_fault
from .params import (
    N_THRUSTERS,
    REDUNDANT_SENSOR_ORDER,
    SENSOR_ORDER,
    SpacecraftParams,
    force_directions,
    sensor_names,
)

__all__ = [
    "REDUNDANT_SENSOR_ORDER",
    "SENSOR_ORDER",
    "SimResult",
    "simulate",
    "simulate_keys",
    "simulate_trial",
]


class SimResult(eqx.Module):
    """Truth and readings of a batch of trials (leading axis n; none for one trial).

    Attributes:
        on: [n, 11] actual thruster state after faults (1 ON, 0 OFF).
        thrust: [n, 11] N, thrust magnitude F_i (Eq. 4.1).
        thruster_force: [n, 11, 3] N, force on the vehicle from each thruster (4.2).
        env_force: [n, 3] N, environmental disturbance force (4.3).
        total_force: [n, 3] N, total force on the vehicle (4.4).
        acceleration: [n, 3] m/s², F / m (4.5), read by the accelerometers.
        velocity: [n, 3] m/s, at the end of the VHM step (4.6).
        position: [n, 3] m, at the end of the VHM step (4.7), read by the GPS.
        readings: [n, n_sensors] sensor readings, biases included, in `sensor_names`.
        sensor_names: static, the reading order (`SENSOR_ORDER`, or
            `REDUNDANT_SENSOR_ORDER` with `redundant_accel`).
    """

    on: Array
    thrust: Array
    thruster_force: Array
    env_force: Array
    total_force: Array
    acceleration: Array
    velocity: Array
    position: Array
    readings: Array
    sensor_names: tuple[str, ...] = eqx.field(static=True)

    def reading(self, name: str) -> Array:
        """[n] readings of sensor `name`, e.g. "accel_x"."""
        if name not in self.sensor_names:
            raise ValueError(f"Unknown sensor {name!r}; sensors: {', '.join(self.sensor_names)}.")
        return self.readings[..., self.sensor_names.index(name)]


_FORCE_DRAWS = N_THRUSTERS + 3  # per force draw: thrust_1..11, env_x..z
_SENSOR_SPLIT = (N_THRUSTERS, N_THRUSTERS, 3, 3, 3)  # cmd, temp, accel, gps, accel2
_SENSOR_DRAWS = sum(_SENSOR_SPLIT)


def simulate_trial(
    params: SpacecraftParams,
    key: Array,
    commands: Array,
    stuck_off: Array,
    stuck_on: Array,
    sensor_bias: Array,
    *,
    dtype: jnp.dtype = jnp.float32,
    r0: Array | None = None,
    v0: Array | None = None,
) -> SimResult:
    """One trial: commands [11], stuck_off [11] bool, stuck_on [11] bool, sensor_bias
    [n_sensors]. Pure and jittable; `simulate_keys` vmaps it. See the module docstring.

    `r0`, `v0` ([3] m, m/s) start the step elsewhere than `params.r0`, `params.v0`
    (the default); `maneuver.simulate_maneuver` carries them from step to step."""

    def c(x):
        return jnp.asarray(x, dtype)

    cmd = c(commands)
    on = jnp.where(stuck_on, c(1.0), jnp.where(stuck_off, c(0.0), cmd))  # [11]
    noisy = jnp.ones_like(on) if params.off_thruster_noise else on
    d = c(force_directions(params))  # [11, 3]
    n_sub = params.n_substeps
    n_draws = n_sub if params.redraw_forces_per_substep else 1
    z = jax.random.normal(key, (n_draws * _FORCE_DRAWS + _SENSOR_DRAWS,), dtype)
    z_force = z[: n_draws * _FORCE_DRAWS].reshape(n_draws, _FORCE_DRAWS)
    z_cmd, z_temp, z_accel, z_gps, z_accel2 = jnp.split(
        z[n_draws * _FORCE_DRAWS :], np.cumsum(_SENSOR_SPLIT)[:-1]
    )

    # Eqs. 4.1-4.5, one row per draw: [n_draws, ...]
    thrust = on[None] * c(params.thrust_nominal) + (
        noisy[None] * c(params.thrust_sd) * z_force[:, :N_THRUSTERS]
    )
    thruster_force = thrust[:, :, None] * d[None]
    env = c(params.env_force_sd) * z_force[:, N_THRUSTERS:]
    total = thruster_force.sum(axis=1) + env
    accel = total / c(params.mass)

    h = params.dt_sim

    def step(state, a):  # Eqs. 4.6-4.7 over one dt_sim substep
        r, v = state
        return (r + v * h + a * (h * h / 2), v + a * h), None

    steps = jnp.broadcast_to(accel, (n_sub, 3))
    start = (c(params.r0 if r0 is None else r0), c(params.v0 if v0 is None else v0))
    (position, velocity), _ = jax.lax.scan(step, start, steps)
    # truth at the end of the step: the last (or only) draw
    thrust, thruster_force, env, total, accel = (
        x[-1] for x in (thrust, thruster_force, env, total, accel)
    )

    parts = [
        cmd + c(params.cmd_sd) * z_cmd,
        c(params.temp_off) + c(params.temp_on - params.temp_off) * on + c(params.temp_sd) * z_temp,
        accel + c(params.accel_sd) * z_accel,
        position + c(params.gps_sd) * z_gps,
    ]
    if params.redundant_accel:
        parts.append(accel + c(params.accel2_sd) * z_accel2)
    readings = jnp.concatenate(parts) + c(sensor_bias)
    return SimResult(
        on=on,
        thrust=thrust,
        thruster_force=thruster_force,
        env_force=env,
        total_force=total,
        acceleration=accel,
        velocity=velocity,
        position=position,
        readings=readings,
        sensor_names=sensor_names(params),
    )


@functools.partial(jax.jit, static_argnames=("dtype",))
def _simulate_batch(params, keys, commands, stuck_off, stuck_on, sensor_bias, dtype):
    trial = functools.partial(simulate_trial, params, dtype=dtype)
    return jax.vmap(trial)(keys, commands, stuck_off, stuck_on, sensor_bias)


def _check_dtype(dtype) -> np.dtype:
    dt = np.dtype(dtype)
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"dtype must be float32 or float64; got {dt}.")
    if dt == np.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype float64 needs jax_enable_x64: jax.config.update(...).")
    return dt


def _n_keys(keys: Array) -> int:
    if jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key):
        if keys.ndim != 1:
            raise ValueError(f"keys must be a [n] array of typed keys; got shape {keys.shape}.")
    elif keys.ndim != 2 or keys.shape[1] != 2 or keys.dtype != jnp.uint32:
        raise ValueError(
            f"keys must be [n] typed keys or [n, 2] uint32 raw keys "
            f"(jax.random.split(key, n)); got {keys.dtype}{list(keys.shape)}."
        )
    return keys.shape[0]


def simulate_keys(
    params: SpacecraftParams,
    keys: Array,
    faults: Faults | None = None,
    commands: Array | None = None,
    *,
    dtype: jnp.dtype = jnp.float32,
) -> SimResult:
    """Simulate one trial per key: keys [n] (typed) or [n, 2] (raw uint32).

    Args:
        params: the vehicle.
        keys: one PRNG key per trial; trial t depends on keys[t] alone.
        faults: a `Faults` batch of n trials built for `sensor_names(params)`;
            None: no faults, all thrusters commanded ON.
        commands: [11] or [n, 11] commands (1 ON, 0 OFF) overriding
            `faults.commands`; None keeps them.
        dtype: float32 (default) or float64 (needs jax_enable_x64).

    Returns:
        A `SimResult` with leading axis n.
    """
    dtype = _check_dtype(dtype)
    n = _n_keys(keys)
    names = sensor_names(params)
    if faults is None:
        faults = no_fault(n, sensors=names)
    if faults.sensor_names != names:
        raise ValueError(
            f"faults were built for {len(faults.sensor_names)} sensors but params read "
            f"{len(names)}: build them with sensors=sensor_names(params)."
        )
    if faults.n_trials != n:
        raise ValueError(f"faults hold {faults.n_trials} trials but {n} keys were given.")
    if commands is None:
        commands = faults.commands
    elif np.shape(commands) not in ((N_THRUSTERS,), (n, N_THRUSTERS)):
        raise ValueError(
            f"commands must have shape ({N_THRUSTERS},) or ({n}, {N_THRUSTERS}); "
            f"got {np.shape(commands)}."
        )
    commands = jnp.broadcast_to(jnp.asarray(commands, dtype), (n, N_THRUSTERS))
    return _simulate_batch(
        params, keys, commands, faults.stuck_off, faults.stuck_on, faults.sensor_bias, dtype
    )


def simulate(
    params: SpacecraftParams,
    key: Array,
    n_trials: int,
    faults: Faults | None = None,
    commands: Array | None = None,
    *,
    dtype: jnp.dtype = jnp.float32,
) -> SimResult:
    """Simulate `n_trials` trials with keys `jax.random.split(key, n_trials)`.

    Trials [a, b) equal `simulate_keys(params, jax.random.split(key, n)[a:b], ...)`
    with the matching slice of `faults`, bit for bit. See `simulate_keys`.
    """
    return simulate_keys(params, jax.random.split(key, n_trials), faults, commands, dtype=dtype)
