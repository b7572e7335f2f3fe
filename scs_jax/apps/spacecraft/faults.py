"""Fault injection for the spacecraft simulator: small per-trial arrays.

A `Faults` batch describes n trials, each with its own faults and commanded maneuver,
so one batch can mix fault classes:

    faults = concat(
        no_fault(1000),
        thruster_stuck_off(1000, 5),
        thruster_stuck_on(1000, "thruster_5"),
        sensor_bias(1000, "accel_x", 9 * 0.00212),
        group_bias(1000, ("gps_x", "gps_y", "gps_z"), 10.0),
    )
    result = simulate(params, key, faults.n_trials, faults)

Thrusters are named as in the thesis, 1-based: thruster 5 is "thruster_5" and lives
at array index 4. Constructors accept either the number (5) or the name. Sensor
faults are step biases added to readings (§4.2); `sensors` must be the order the
simulator reads in, `sensor_names(params)` (default `SENSOR_ORDER`, 28 readings).

Observability (SPEC §10.8): every maneuver commands all thrusters ON (§4.2), which
makes a stuck-OFF thruster visible but hides a stuck-ON one, so `thruster_stuck_on`
commands its thruster OFF in its trials.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import numpy as np

from .params import N_THRUSTERS, SENSOR_ORDER, THRUSTER_NAMES

__all__ = [
    "Faults",
    "concat",
    "faulty_objects",
    "group_bias",
    "no_fault",
    "sensor_bias",
    "thruster_index",
    "thruster_stuck_off",
    "thruster_stuck_on",
]


class Faults(eqx.Module):
    """Faults and commands of n trials (numpy arrays; the simulator casts them).

    Attributes:
        stuck_off: [n, 11] bool, thruster valve stuck closed: no thrust whatever
            the command.
        stuck_on: [n, 11] bool, valve stuck open: thrust whatever the command.
        sensor_bias: [n, n_sensors] float, added to the readings (sensor units).
        commands: [n, 11] float, the commanded maneuver (1 = ON, 0 = OFF).
        sensor_names: static, the reading order `sensor_bias` follows.
    """

    stuck_off: np.ndarray
    stuck_on: np.ndarray
    sensor_bias: np.ndarray
    commands: np.ndarray
    sensor_names: tuple[str, ...] = eqx.field(static=True, default=SENSOR_ORDER)

    def __check_init__(self) -> None:
        n = np.shape(self.stuck_off)[0] if np.ndim(self.stuck_off) else -1
        shapes = {
            "stuck_off": (n, N_THRUSTERS),
            "stuck_on": (n, N_THRUSTERS),
            "sensor_bias": (n, len(self.sensor_names)),
            "commands": (n, N_THRUSTERS),
        }
        for field, shape in shapes.items():
            if np.shape(getattr(self, field)) != shape:
                raise ValueError(
                    f"Faults.{field} must have shape {shape} (n_trials, ...); "
                    f"got {np.shape(getattr(self, field))}."
                )
        if isinstance(self.stuck_off, np.ndarray) and isinstance(self.stuck_on, np.ndarray):
            both = np.argwhere(self.stuck_off & self.stuck_on)
            if both.size:
                t, i = both[0]
                raise ValueError(
                    f"Faults: thruster_{i + 1} is both stuck on and stuck off in trial {t}."
                )

    @property
    def n_trials(self) -> int:
        return int(np.shape(self.commands)[0])


def thruster_index(thruster: int | str) -> int:
    """Array index of a thruster given as its thesis number (1..11) or name "thruster_i"."""
    if isinstance(thruster, str):
        if thruster not in THRUSTER_NAMES:
            raise ValueError(
                f"Unknown thruster {thruster!r}: use 'thruster_1' .. 'thruster_{N_THRUSTERS}'."
            )
        return THRUSTER_NAMES.index(thruster)
    if isinstance(thruster, bool) or not isinstance(thruster, int | np.integer):
        raise ValueError(f"A thruster is a number 1..{N_THRUSTERS} or a name; got {thruster!r}.")
    if not 1 <= thruster <= N_THRUSTERS:
        raise ValueError(
            f"Thruster numbers are 1-based, 1..{N_THRUSTERS} as in the thesis; got {thruster}."
        )
    return int(thruster) - 1


def _check_n(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"n (the number of trials) must be an int >= 0; got {n!r}.")
    return int(n)


def _batch(n: int, sensors: Sequence[str], *, off=(), on=(), bias=None) -> Faults:
    """n identical trials: thruster indices `off` stuck off, `on` stuck on and
    commanded OFF, the rest commanded ON; `bias` maps sensor index -> bias."""
    n = _check_n(n)
    sensors = tuple(sensors)
    stuck_off = np.zeros((n, N_THRUSTERS), dtype=bool)
    stuck_on = np.zeros((n, N_THRUSTERS), dtype=bool)
    sensor_bias = np.zeros((n, len(sensors)))
    commands = np.ones((n, N_THRUSTERS))
    stuck_off[:, list(off)] = True
    stuck_on[:, list(on)] = True
    commands[:, list(on)] = 0.0
    for j, b in (bias or {}).items():
        sensor_bias[:, j] = b
    return Faults(stuck_off, stuck_on, sensor_bias, commands, sensor_names=sensors)


def no_fault(n: int, *, sensors: Sequence[str] = SENSOR_ORDER) -> Faults:
    """n healthy trials, all thrusters commanded ON (§4.2)."""
    return _batch(n, sensors)


def thruster_stuck_off(
    n: int, thruster: int | str, *, sensors: Sequence[str] = SENSOR_ORDER
) -> Faults:
    """n trials with `thruster` (1-based number or name) stuck OFF, all commanded ON."""
    return _batch(n, sensors, off=(thruster_index(thruster),))


def thruster_stuck_on(
    n: int, thruster: int | str, *, sensors: Sequence[str] = SENSOR_ORDER
) -> Faults:
    """n trials with `thruster` stuck ON and commanded OFF (so the fault is observable).

    The other thrusters are commanded ON as usual (SPEC §10.8).
    """
    return _batch(n, sensors, on=(thruster_index(thruster),))


def group_bias(
    n: int,
    names: Sequence[str],
    bias: float | Sequence[float],
    *,
    sensors: Sequence[str] = SENSOR_ORDER,
) -> Faults:
    """n trials with a step `bias` on every sensor of `names` (a common-cause fault).

    `bias` is one value for all of them or one per name, in the sensors' units.
    """
    sensors = tuple(sensors)
    names = (names,) if isinstance(names, str) else tuple(names)
    unknown = [s for s in names if s not in sensors]
    if unknown:
        raise ValueError(f"Unknown sensor {unknown[0]!r}; sensors: {', '.join(sensors)}.")
    try:
        b = np.broadcast_to(np.asarray(bias, dtype=np.float64), (len(names),))
    except (TypeError, ValueError):
        raise ValueError(
            f"bias must be one number or one per sensor of {names}; got {bias!r}."
        ) from None
    if not np.all(np.isfinite(b)):
        raise ValueError(f"A sensor bias must be finite; got {bias!r}.")
    return _batch(
        n, sensors, bias={sensors.index(s): float(v) for s, v in zip(names, b, strict=True)}
    )


def sensor_bias(n: int, name: str, bias: float, *, sensors: Sequence[str] = SENSOR_ORDER) -> Faults:
    """n trials with a step `bias` on sensor `name`, e.g. ("accel_x", 9 * 0.00212)."""
    if not isinstance(name, str):
        raise ValueError(f"sensor_bias takes one sensor name; got {name!r} (see group_bias).")
    return group_bias(n, (name,), bias, sensors=sensors)


def concat(*batches: Faults) -> Faults:
    """One batch holding the trials of `batches` in order (same sensor order)."""
    if not batches:
        raise ValueError("concat needs at least one Faults batch.")
    sensors = batches[0].sensor_names
    if any(b.sensor_names != sensors for b in batches):
        raise ValueError("concat: every Faults batch must use the same sensor order.")
    return Faults(
        stuck_off=np.concatenate([b.stuck_off for b in batches]),
        stuck_on=np.concatenate([b.stuck_on for b in batches]),
        sensor_bias=np.concatenate([b.sensor_bias for b in batches]),
        commands=np.concatenate([b.commands for b in batches]),
        sensor_names=sensors,
    )


def faulty_objects(faults: Faults) -> list[tuple[str, ...]]:
    """Per trial, the names of the faulty objects: thrusters stuck either way, then
    biased sensors, e.g. [(), ("thruster_5",), ("gps_x", "gps_y", "gps_z")]."""
    stuck = np.asarray(faults.stuck_off) | np.asarray(faults.stuck_on)
    biased = np.asarray(faults.sensor_bias) != 0
    return [
        tuple(THRUSTER_NAMES[i] for i in np.flatnonzero(s))
        + tuple(faults.sensor_names[j] for j in np.flatnonzero(b))
        for s, b in zip(stuck, biased, strict=True)
    ]
