"""The maneuver's fault table: one fault (or none) per trajectory, with its timing.

`TimeFaults` and its constructors (`no_fault`, `stuck_off`, `stuck_on`, `bias`, `drift`,
`intermittent`, `intermittent_stuck_off`, `concat`); the fault kinds and their timing
rules are described in `scs_jax.apps.spacecraft.maneuver`, which re-exports every name.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from types import ModuleType

import equinox as eqx
import numpy as np

from .faults import thruster_index
from .params import N_THRUSTERS, SENSOR_ORDER, THRUSTER_NAMES

__all__ = [
    "FAULT_KINDS",
    "TimeFaults",
    "bias",
    "concat",
    "drift",
    "intermittent",
    "intermittent_stuck_off",
    "no_fault",
    "stuck_off",
    "stuck_on",
]

FAULT_KINDS = ("none", "stuck_off", "stuck_on", "bias", "drift", "intermittent")
"""`TimeFaults.kind` codes: the index of the name here."""
_NONE, _STUCK_OFF, _STUCK_ON, _BIAS, _DRIFT, _INTERMITTENT = range(len(FAULT_KINDS))
_FIELDS = ("kind", "thruster", "sensor", "onset", "size", "on_steps", "off_steps")


def _is_int(x: object) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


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
