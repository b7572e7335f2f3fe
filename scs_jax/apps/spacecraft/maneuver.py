"""A maneuver: the spacecraft over T VHM steps, with faults that start, drift and recur.

    params = SpacecraftParams()
    commands = firing_schedule(20)                              # [20, 11], 1 Hz
    faults = concat(
        no_fault(100),
        stuck_off(100, 5, onset=(2, 15), seed=1),              # random onsets in [2, 15)
        drift(100, "accel_x", 0.001, onset=5),
        intermittent(100, "gps_y", 10.0, onset=3, on_steps=2, off_steps=3),
    )
    result = simulate_maneuver(params, jax.random.key(0), faults, commands)
    result.readings                                             # [400, 20, 28]
    result.reading("accel_x")                                   # [400, 20]

Each step t = 0 .. T-1 is one `simulate_trial` (one VHM step of `dt_vhm`, thesis §4.2)
with that step's commands and the faults active at that step. The truth carries over:
step t starts from the position and velocity at the end of step t-1, step 0 from
`params.r0`, `params.v0`. Every per-step output is the truth or reading at the *end*
of the step. Sensor faults do not feed back into the truth (there is no controller).

Keys: trajectory b uses `key_b = jax.random.split(key, B)[b]`, and its step t calls
`simulate_trial` with `jax.random.fold_in(key_b, t)`, so a trajectory depends on its
own key alone and step t's noise on t alone (not on T). The navigation fix of step t
draws from `fold_in(fold_in(key_b, 2**32 - 1), t)`, a separate stream: changing
`fix_sd` changes only `fix`.

Fault kinds (`FAULT_KINDS`), one fault (or none) per trajectory, `onset` inclusive
(the fault acts from step `onset` on; an onset >= T never starts within the maneuver):

    none          no fault, onset -1
    stuck_off     the thruster gives no thrust from onset on, whatever the command
    stuck_on      the thruster thrusts from onset on, whatever the command
    bias          a step bias `size` (sensor units) on one sensor from onset on
    drift         a ramp on one sensor: bias at step t = rate · (t - onset + 1), so
                  `rate` at onset, 2·rate one step later (rate in sensor units per step)
    intermittent  active for `on_steps` steps, inactive for `off_steps`, repeating
                  from onset: active at t iff t >= onset and
                  (t - onset) mod (on_steps + off_steps) < on_steps; it is a bias
                  `size` on a sensor (`intermittent`) or a stuck-off thruster
                  (`intermittent_stuck_off`)

A stuck-off thruster shows only while commanded ON and a stuck-on one only while
commanded OFF, so `firing_schedule("cycle")` switches every thruster both ways within
two steps. Thrusters are 1-based numbers or names ("thruster_5"), as in `faults`.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .maneuver_faults import (
    _DRIFT,
    _INTERMITTENT,
    _STUCK_OFF,
    _STUCK_ON,
    FAULT_KINDS,
    TimeFaults,
    _active,
    _is_int,
    bias,
    concat,
    drift,
    intermittent,
    intermittent_stuck_off,
    no_fault,
    stuck_off,
    stuck_on,
)
from .params import N_THRUSTERS, SpacecraftParams, sensor_names
from .simulator import _check_dtype, simulate_trial

__all__ = [
    "FAULT_KINDS",
    "ManeuverResult",
    "TimeFaults",
    "bias",
    "concat",
    "drift",
    "firing_schedule",
    "intermittent",
    "intermittent_stuck_off",
    "no_fault",
    "simulate_maneuver",
    "stuck_off",
    "stuck_on",
]

_FIX_STREAM = np.uint32(2**32 - 1)  # fold_in(key_b, this): the navigation fix's keys
_PATTERNS = ("cycle", "random", "all_on")


def firing_schedule(
    n_steps: int, *, pattern: str = "cycle", seed: int = 0, p_on: float = 0.5
) -> np.ndarray:
    """[n_steps, 11] float64 thruster commands (1 ON, 0 OFF), one row per VHM step.

    Patterns:
        "cycle": odd-numbered thrusters (1, 3, .., 11) ON at even steps, even-numbered
            ones (2, 4, .., 10) ON at odd steps: every thruster is ON and OFF within
            two steps, so stuck-off and stuck-on faults both show.
        "random": each thruster ON with probability `p_on` at each step, drawn from
            `np.random.default_rng(seed)`.
        "all_on": every thruster ON at every step (the thesis's maneuver, §4.2).
    """
    if not _is_int(n_steps) or n_steps < 1:
        raise ValueError(f"n_steps must be an int >= 1; got {n_steps!r}.")
    if pattern not in _PATTERNS:
        raise ValueError(f"Unknown pattern {pattern!r}; use one of {', '.join(_PATTERNS)}.")
    if not _is_int(seed) or seed < 0:
        raise ValueError(f"seed must be an int >= 0; got {seed!r}.")
    if isinstance(p_on, bool) or not isinstance(p_on, int | float) or not 0 <= p_on <= 1:
        raise ValueError(f"p_on must be a probability in [0, 1]; got {p_on!r}.")
    t = np.arange(n_steps)[:, None]
    i = np.arange(N_THRUSTERS)[None, :]  # array index: thruster i + 1
    if pattern == "cycle":
        on = (i + t) % 2 == 0
    elif pattern == "random":
        on = np.random.default_rng(seed).random((n_steps, N_THRUSTERS)) < p_on
    else:
        on = np.ones((n_steps, N_THRUSTERS), dtype=bool)
    return on.astype(np.float64)


class ManeuverResult(eqx.Module):
    """Truth and readings of B trajectories over T steps, at the end of each step.

    Attributes:
        readings: [B, T, n_sensors] sensor readings, faults included, in `sensor_names`.
        position: [B, T, 3] m, truth (read by the GPS).
        velocity: [B, T, 3] m/s, truth.
        acceleration: [B, T, 3] m/s², truth (read by the accelerometers).
        on: [B, T, 11] actual thruster state after faults (1 ON, 0 OFF).
        commands: [B, T, 11] commanded state.
        fix: [B, T, 6] navigation fix: truth (position, velocity) + N(0, fix_sd²).
        active: [B, T] bool, whether the trajectory's fault acts at each step.
        onset: [B] first faulty step, -1 for none.
        sensor_names: static, the reading order.
    """

    readings: Array
    position: Array
    velocity: Array
    acceleration: Array
    on: Array
    commands: Array
    fix: Array
    active: Array
    onset: Array
    sensor_names: tuple[str, ...] = eqx.field(static=True)

    def reading(self, name: str) -> Array:
        """[B, T] readings of sensor `name`, e.g. "accel_x"."""
        if name not in self.sensor_names:
            raise ValueError(f"Unknown sensor {name!r}; sensors: {', '.join(self.sensor_names)}.")
        return self.readings[..., self.sensor_names.index(name)]


def _trajectory(params, key, commands, fault, fix_sd, *, dtype):
    """One trajectory: key, commands [T, 11], fault a tuple of scalars (kind, thruster,
    sensor, onset, size, on_steps, off_steps), fix_sd [2]. One scan over the T steps."""
    kind, thruster, sensor, onset, size, on_steps, off_steps = fault
    n_sensors = len(sensor_names(params))
    fix_key = jax.random.fold_in(key, _FIX_STREAM)
    fix_scale = jnp.repeat(fix_sd, 3)  # [6]

    def step(state, xs):
        r, v = state
        t, cmd = xs
        active = _active(kind, onset, on_steps, off_steps, t, jnp)
        at_thruster = active & (jnp.arange(N_THRUSTERS, dtype=jnp.int32) == thruster)
        amount = jnp.where(kind == _DRIFT, size * (t - onset + 1).astype(dtype), size)
        at_sensor = active & (jnp.arange(n_sensors, dtype=jnp.int32) == sensor)
        sensor_bias = jnp.where(at_sensor, amount, 0.0)
        sim = simulate_trial(
            params,
            jax.random.fold_in(key, t),
            cmd,
            at_thruster & ((kind == _STUCK_OFF) | (kind == _INTERMITTENT)),
            at_thruster & (kind == _STUCK_ON),
            sensor_bias,
            dtype=dtype,
            r0=r,
            v0=v,
        )
        truth = jnp.concatenate([sim.position, sim.velocity])
        noise = jax.random.normal(jax.random.fold_in(fix_key, t), (6,), dtype)
        out = (
            sim.readings,
            sim.position,
            sim.velocity,
            sim.acceleration,
            sim.on,
            truth + fix_scale * noise,
            active,
        )
        return (sim.position, sim.velocity), out

    c = functools.partial(jnp.asarray, dtype=dtype)
    steps = (jnp.arange(commands.shape[0], dtype=jnp.int32), commands)
    _, out = jax.lax.scan(step, (c(params.r0), c(params.v0)), steps)
    return out


@functools.partial(jax.jit, static_argnames=("dtype",))
def _simulate_batch(params, keys, commands, fault, fix_sd, dtype):
    trajectory = functools.partial(_trajectory, params, fix_sd=fix_sd, dtype=dtype)
    return jax.vmap(trajectory)(keys, commands, fault)


def _check_key(key: Array) -> None:
    typed = jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
    if (typed and key.shape != ()) or (
        not typed and (key.shape != (2,) or key.dtype != jnp.uint32)
    ):
        raise ValueError(
            "key must be one PRNG key: jax.random.key(seed) or jax.random.PRNGKey(seed); "
            f"got {key.dtype}{list(key.shape)}."
        )


def simulate_maneuver(
    params: SpacecraftParams,
    key: Array,
    faults: TimeFaults,
    commands: np.ndarray | Array,
    *,
    fix_sd: tuple[float, float] = (0.1, 0.001),
    dtype: jnp.dtype = jnp.float32,
) -> ManeuverResult:
    """Simulate B = `faults.n_trials` trajectories of T steps each (see the module doc).

    Args:
        params: the vehicle; `params.r0`, `params.v0` start step 0.
        key: one PRNG key; trajectory b uses `jax.random.split(key, B)[b]`.
        faults: a `TimeFaults` batch built with `sensors=sensor_names(params)`.
        commands: [T, 11] (shared) or [B, T, 11] commands, 1 ON, 0 OFF, one row per step
            (`firing_schedule`).
        fix_sd: σ of the navigation fix's position (m) and velocity (m/s), >= 0.
        dtype: float32 (default) or float64 (needs jax_enable_x64).

    Returns:
        A `ManeuverResult` with leading axes [B, T].
    """
    dtype = _check_dtype(dtype)
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    _check_key(key)
    names = sensor_names(params)
    if faults.sensor_names != names:
        raise ValueError(
            f"faults were built for {len(faults.sensor_names)} sensors but params read "
            f"{len(names)}: build them with sensors=sensor_names(params)."
        )
    n = faults.n_trials
    shape = np.shape(commands)
    if len(shape) not in (2, 3) or shape[-1] != N_THRUSTERS or shape[-2] < 1:
        raise ValueError(
            f"commands must have shape (T, {N_THRUSTERS}) or ({n}, T, {N_THRUSTERS}) with "
            f"T >= 1; got {shape}."
        )
    if len(shape) == 3 and shape[0] != n:
        raise ValueError(f"commands hold {shape[0]} trajectories but faults hold {n}.")
    sd = np.asarray(fix_sd, dtype=np.float64) if np.ndim(fix_sd) == 1 else None
    if sd is None or sd.shape != (2,) or not np.all(np.isfinite(sd)) or np.any(sd < 0):
        raise ValueError(
            f"fix_sd must be two finite numbers >= 0 (position m, velocity m/s); got {fix_sd!r}."
        )
    n_steps = shape[-2]
    commands = jnp.broadcast_to(jnp.asarray(commands, dtype), (n, n_steps, N_THRUSTERS))
    # an onset >= T never starts: clip it to T so it fits int32
    onset = np.where(faults.onset >= 0, np.minimum(faults.onset, n_steps), -1)
    fault = (
        jnp.asarray(faults.kind, jnp.int32),
        jnp.asarray(faults.thruster, jnp.int32),
        jnp.asarray(faults.sensor, jnp.int32),
        jnp.asarray(onset, jnp.int32),
        jnp.asarray(faults.size, dtype),
        jnp.asarray(np.minimum(faults.on_steps, n_steps), jnp.int32),
        jnp.asarray(np.minimum(faults.off_steps, n_steps), jnp.int32),
    )
    keys = jax.random.split(key, n)
    out = _simulate_batch(params, keys, commands, fault, jnp.asarray(sd, dtype), dtype)
    readings, position, velocity, acceleration, on, fix, active = out
    return ManeuverResult(
        readings=readings,
        position=position,
        velocity=velocity,
        acceleration=acceleration,
        on=on,
        commands=commands,
        fix=fix,
        active=active,
        onset=jnp.asarray(faults.onset),
        sensor_names=names,
    )
