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
from collections.abc import Sequence
from types import ModuleType

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .faults import thruster_index
from .params import N_THRUSTERS, SENSOR_ORDER, THRUSTER_NAMES, SpacecraftParams, sensor_names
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

FAULT_KINDS = ("none", "stuck_off", "stuck_on", "bias", "drift", "intermittent")
"""`TimeFaults.kind` codes: the index of the name here."""
_NONE, _STUCK_OFF, _STUCK_ON, _BIAS, _DRIFT, _INTERMITTENT = range(len(FAULT_KINDS))
_FIX_STREAM = np.uint32(2**32 - 1)  # fold_in(key_b, this): the navigation fix's keys
_PATTERNS = ("cycle", "random", "all_on")
_FIELDS = ("kind", "thruster", "sensor", "onset", "size", "on_steps", "off_steps")


def _is_int(x: object) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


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


def _active(kind, onset, on_steps, off_steps, t, xp: ModuleType):
    """Whether each fault is active at step t (broadcasting; numpy or jax.numpy)."""
    period = xp.maximum(on_steps + off_steps, 1)
    recurring = (t - onset) % period < on_steps
    return (kind != _NONE) & (t >= onset) & ((kind != _INTERMITTENT) | recurring)


class TimeFaults(eqx.Module):
    """One fault (or none) per trajectory with its timing, for B trajectories.

    Attributes (numpy arrays, [B]):
        kind: int, the index of the fault's name in `FAULT_KINDS`.
        thruster: int, array index 0..10 of the faulty thruster, -1 for a sensor fault
            or none.
        sensor: int, column of the faulty sensor in `sensor_names`, -1 for a thruster
            fault or none.
        onset: int, first faulty step (inclusive); -1 for no fault. An onset >= T never
            starts within a T-step maneuver.
        size: float, the bias (bias, intermittent) in sensor units, the rate per step
            (drift); 0 otherwise.
        on_steps, off_steps: int, the intermittent pattern; 0 for other kinds.
        sensor_names: static, the reading order `sensor` indexes.
    """

    kind: np.ndarray
    thruster: np.ndarray
    sensor: np.ndarray
    onset: np.ndarray
    size: np.ndarray
    on_steps: np.ndarray
    off_steps: np.ndarray
    sensor_names: tuple[str, ...] = eqx.field(static=True, default=SENSOR_ORDER)

    def __check_init__(self) -> None:
        n = np.shape(self.kind)[0] if np.ndim(self.kind) == 1 else -1
        for field in _FIELDS:
            if np.shape(getattr(self, field)) != (n,):
                raise ValueError(
                    f"TimeFaults.{field} must have shape (n_trials,) = ({n},); "
                    f"got {np.shape(getattr(self, field))}."
                )
        if not all(isinstance(getattr(self, f), np.ndarray) for f in _FIELDS):
            return  # values are checked on numpy arrays only
        for field in _FIELDS:
            want = np.floating if field == "size" else np.integer
            if not np.issubdtype(getattr(self, field).dtype, want):
                raise ValueError(
                    f"TimeFaults.{field} must hold {want.__name__} values; "
                    f"got {getattr(self, field).dtype}."
                )
        kind, thr, sen, onset = self.kind, self.thruster, self.sensor, self.onset
        checks = (
            ("kind", (kind < 0) | (kind >= len(FAULT_KINDS)), f"in 0..{len(FAULT_KINDS) - 1}"),
            ("thruster", (thr < -1) | (thr >= N_THRUSTERS), f"-1 or 0..{N_THRUSTERS - 1}"),
            ("sensor", (sen < -1) | (sen >= len(self.sensor_names)), "-1 or a sensor column"),
            ("onset", np.where(kind == _NONE, onset != -1, onset < 0), "-1 for none, else >= 0"),
            (
                "on_steps",
                self.on_steps < np.where(kind == _INTERMITTENT, 1, 0),
                ">= 1 for an intermittent fault",
            ),
            ("off_steps", self.off_steps < 0, ">= 0"),
            ("size", ~np.isfinite(self.size), "finite"),
        )
        for field, bad, want in checks:
            if np.any(bad):
                b = int(np.flatnonzero(bad)[0])
                raise ValueError(
                    f"TimeFaults.{field} must be {want}; trajectory {b} has "
                    f"{getattr(self, field)[b]}."
                )
        wants_thruster = np.isin(kind, (_STUCK_OFF, _STUCK_ON))
        wants_sensor = np.isin(kind, (_BIAS, _DRIFT))
        objects = (thr >= 0).astype(int) + (sen >= 0)
        bad = np.flatnonzero(
            (wants_thruster & ((thr < 0) | (sen >= 0)))
            | (wants_sensor & ((sen < 0) | (thr >= 0)))
            | ((kind == _INTERMITTENT) & (objects != 1))
            | ((kind == _NONE) & (objects != 0))
        )
        if bad.size:
            b = int(bad[0])
            raise ValueError(
                f"TimeFaults: trajectory {b}'s {FAULT_KINDS[kind[b]]} fault has thruster "
                f"{thr[b]} and sensor {sen[b]}; stuck faults need a thruster, sensor faults "
                "a sensor, intermittent exactly one, none neither (-1 for absent)."
            )

    @property
    def n_trials(self) -> int:
        return int(np.shape(self.kind)[0])

    def active(self, n_steps: int) -> np.ndarray:
        """[B, n_steps] bool: whether each trajectory's fault acts at each step."""
        if not _is_int(n_steps) or n_steps < 0:
            raise ValueError(f"n_steps must be an int >= 0; got {n_steps!r}.")
        col = np.s_[:, None]
        return _active(
            self.kind[col],
            self.onset[col],
            self.on_steps[col],
            self.off_steps[col],
            np.arange(n_steps)[None, :],
            np,
        )

    def kind_name(self, i: int) -> str:
        """The kind of trajectory i's fault, a name of `FAULT_KINDS`."""
        return FAULT_KINDS[int(self.kind[i])]

    def faulty_object(self, i: int) -> str | None:
        """The model object of trajectory i's fault ("thruster_5", "accel_x"), None if none."""
        if self.thruster[i] >= 0:
            return THRUSTER_NAMES[int(self.thruster[i])]
        if self.sensor[i] >= 0:
            return self.sensor_names[int(self.sensor[i])]
        return None


def _check_n(n: int) -> int:
    if not _is_int(n) or n < 0:
        raise ValueError(f"n (the number of trajectories) must be an int >= 0; got {n!r}.")
    return int(n)


def _onsets(n: int, onset: int | Sequence[int] | tuple[int, int], seed: int | None) -> np.ndarray:
    """[n] int64 onsets from an int, a [n] sequence, or a (lo, hi) range drawn with seed."""
    if isinstance(onset, tuple):
        if len(onset) != 2 or not all(_is_int(x) for x in onset) or not 0 <= onset[0] < onset[1]:
            raise ValueError(
                f"A random onset is a tuple (lo, hi) of ints with 0 <= lo < hi; got {onset!r} "
                "(pass a list or array for one onset per trajectory)."
            )
        if seed is not None and (not _is_int(seed) or seed < 0):
            raise ValueError(f"seed must be an int >= 0; got {seed!r}.")
        return np.random.default_rng(seed or 0).integers(onset[0], onset[1], size=n)
    if seed is not None:
        raise ValueError("seed is used only with a random onset (lo, hi).")
    if _is_int(onset):
        values = np.full(n, int(onset), dtype=np.int64)
    else:
        values = np.asarray(onset)
        if values.shape != (n,) or not np.issubdtype(values.dtype, np.integer):
            raise ValueError(f"onset must be an int, a (lo, hi) tuple or {n} ints; got {onset!r}.")
        values = values.astype(np.int64)
    if np.any(values < 0):
        raise ValueError(f"An onset is a step >= 0; got {int(values.min())}.")
    return values


def _finite(name: str, x: float) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a number; got {x!r}.")
    if not np.isfinite(x):
        raise ValueError(f"{name} must be finite; got {x!r}.")
    return float(x)


def _steps(name: str, x: int, lower: int) -> int:
    if not _is_int(x) or x < lower:
        raise ValueError(f"{name} must be an int >= {lower}; got {x!r}.")
    return int(x)


def _sensor(name: str, sensors: Sequence[str]) -> int:
    if not isinstance(name, str) or name not in sensors:
        raise ValueError(f"Unknown sensor {name!r}; sensors: {', '.join(sensors)}.")
    return tuple(sensors).index(name)


def _faults(n, kind, onset, seed, sensors, *, thruster=-1, sensor=-1, size=0.0, on=0, off=0):
    n = _check_n(n)
    full = functools.partial(np.full, n)
    return TimeFaults(
        kind=full(kind, dtype=np.int64),
        thruster=full(thruster, dtype=np.int64),
        sensor=full(sensor, dtype=np.int64),
        onset=full(-1, dtype=np.int64) if kind == _NONE else _onsets(n, onset, seed),
        size=full(size, dtype=np.float64),
        on_steps=full(on, dtype=np.int64),
        off_steps=full(off, dtype=np.int64),
        sensor_names=tuple(sensors),
    )


Onset = int | Sequence[int] | tuple[int, int]


def no_fault(n: int, *, sensors: Sequence[str] = SENSOR_ORDER) -> TimeFaults:
    """n healthy trajectories."""
    return _faults(n, _NONE, -1, None, sensors)


def stuck_off(
    n: int,
    thruster: int | str,
    onset: Onset,
    *,
    seed: int | None = None,
    sensors: Sequence[str] = SENSOR_ORDER,
) -> TimeFaults:
    """n trajectories with `thruster` stuck OFF from step `onset` on.

    `onset`: an int, n ints, or a tuple (lo, hi) for uniform random onsets in [lo, hi)
    drawn with `np.random.default_rng(seed)` (seed None: 0).
    """
    i = thruster_index(thruster)
    return _faults(n, _STUCK_OFF, onset, seed, sensors, thruster=i)


def stuck_on(
    n: int,
    thruster: int | str,
    onset: Onset,
    *,
    seed: int | None = None,
    sensors: Sequence[str] = SENSOR_ORDER,
) -> TimeFaults:
    """n trajectories with `thruster` stuck ON from step `onset` on (see `stuck_off`)."""
    i = thruster_index(thruster)
    return _faults(n, _STUCK_ON, onset, seed, sensors, thruster=i)


def bias(
    n: int,
    sensor: str,
    size: float,
    onset: Onset,
    *,
    seed: int | None = None,
    sensors: Sequence[str] = SENSOR_ORDER,
) -> TimeFaults:
    """n trajectories with a step bias `size` (sensor units) on `sensor` from `onset` on."""
    j = _sensor(sensor, sensors)
    return _faults(n, _BIAS, onset, seed, sensors, sensor=j, size=_finite("size", size))


def drift(
    n: int,
    sensor: str,
    rate: float,
    onset: Onset,
    *,
    seed: int | None = None,
    sensors: Sequence[str] = SENSOR_ORDER,
) -> TimeFaults:
    """n trajectories with a ramp on `sensor`: bias rate · (t - onset + 1) at step t >= onset.

    `rate` is in sensor units per step.
    """
    j = _sensor(sensor, sensors)
    return _faults(n, _DRIFT, onset, seed, sensors, sensor=j, size=_finite("rate", rate))


def intermittent(
    n: int,
    sensor: str,
    size: float,
    onset: Onset,
    on_steps: int,
    off_steps: int,
    *,
    seed: int | None = None,
    sensors: Sequence[str] = SENSOR_ORDER,
) -> TimeFaults:
    """n trajectories with a bias `size` on `sensor` that comes and goes.

    Active `on_steps` (>= 1) steps, inactive `off_steps` (>= 0), repeating from `onset`.
    """
    j = _sensor(sensor, sensors)
    on, off = _steps("on_steps", on_steps, 1), _steps("off_steps", off_steps, 0)
    size = _finite("size", size)
    return _faults(n, _INTERMITTENT, onset, seed, sensors, sensor=j, size=size, on=on, off=off)


def intermittent_stuck_off(
    n: int,
    thruster: int | str,
    onset: Onset,
    on_steps: int,
    off_steps: int,
    *,
    seed: int | None = None,
    sensors: Sequence[str] = SENSOR_ORDER,
) -> TimeFaults:
    """n trajectories with `thruster` stuck OFF `on_steps` steps, working `off_steps`,
    repeating from `onset`."""
    i = thruster_index(thruster)
    on, off = _steps("on_steps", on_steps, 1), _steps("off_steps", off_steps, 0)
    return _faults(n, _INTERMITTENT, onset, seed, sensors, thruster=i, on=on, off=off)


def concat(*faults: TimeFaults) -> TimeFaults:
    """One batch holding the trajectories of `faults` in order (same sensor order)."""
    if not faults:
        raise ValueError("concat needs at least one TimeFaults batch.")
    sensors = faults[0].sensor_names
    if any(f.sensor_names != sensors for f in faults):
        raise ValueError("concat: every TimeFaults batch must use the same sensor order.")
    return TimeFaults(
        **{k: np.concatenate([getattr(f, k) for f in faults]) for k in _FIELDS},
        sensor_names=sensors,
    )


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
