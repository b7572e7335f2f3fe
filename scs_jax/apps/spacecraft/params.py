"""Parameters of the thesis's spacecraft (ch. 4, Tables 1-3) as one frozen config.

    params = SpacecraftParams()                      # the thesis's values
    ln200 = params.replace(accel_sd=LN200_ACCEL_SD)  # a new, validated instance

Units: metres, seconds, newtons, kilograms, kelvin. Every σ is a standard deviation.

Sign convention (SPEC §10.6, thesis Eq. 4.2): `thruster_directions` are the *nozzle*
directions of Table 1; thrust opposes the nozzle, so the force on the vehicle from
thruster i is `-F_i * dir_i`. `force_directions(params)` returns `-dir`, the force on
the vehicle per newton of thrust; the simulator and the constraint model both use it
(the model's Eq. 4.11 `cmd * Fnom * d_k` takes `d_k` from it), so there is one
convention everywhere.

Names: thrusters are "thruster_1" .. "thruster_11" as in the thesis (1-based); array
index i holds thruster i + 1. Sensor order: see `SENSOR_ORDER`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..._validation import traced as _traced

__all__ = [
    "AXES",
    "IMU_SAMPLE_RATE_HZ",
    "LN200_ACCEL_SD",
    "LN200_RW",
    "MIMU_ACCEL_SD",
    "MIMU_RW",
    "N_THRUSTERS",
    "REDUNDANT_SENSOR_ORDER",
    "SENSOR_ORDER",
    "TABLE1_DIRECTIONS",
    "TABLE1_LOCATIONS",
    "THRUSTER_NAMES",
    "SpacecraftParams",
    "accel_sd_from_random_walk",
    "axes_of",
    "force_directions",
    "sensor_names",
]

N_THRUSTERS = 11
AXES = ("x", "y", "z")
THRUSTER_NAMES = tuple(f"thruster_{i}" for i in range(1, N_THRUSTERS + 1))

SENSOR_ORDER = (
    tuple(f"cmd_{i}" for i in range(1, N_THRUSTERS + 1))
    + tuple(f"temp_{i}" for i in range(1, N_THRUSTERS + 1))
    + tuple(f"accel_{k}" for k in AXES)
    + tuple(f"gps_{k}" for k in AXES)
)
"""The 28 readings, in order: cmd_1..cmd_11, temp_1..temp_11, accel_x..z, gps_x..z."""

REDUNDANT_SENSOR_ORDER = SENSOR_ORDER + tuple(f"accel2_{k}" for k in AXES)
"""`SENSOR_ORDER` then the second (LN200) accelerometer set accel2_x..z: 31 readings."""

MIMU_RW = 0.00015
"""Honeywell MIMU accelerometer random walk, m/s/√s (Table 3)."""
LN200_RW = 0.00049
"""Litton LN200 accelerometer random walk, m/s/√s (Table 3)."""
IMU_SAMPLE_RATE_HZ = 200.0
"""Sample rate assumed to turn random walk into white-noise σ (Eq. 4.27)."""


def accel_sd_from_random_walk(rw: float, rate_hz: float = IMU_SAMPLE_RATE_HZ) -> float:
    """White-noise σ in m/s² of an accelerometer with random walk `rw` m/s/√s (Eq. 4.27).

    `σ = rw · √rate`: MIMU 0.00015 · √200 = 0.002121, LN200 0.00049 · √200 = 0.006930.
    """
    return rw * math.sqrt(rate_hz)


MIMU_ACCEL_SD = accel_sd_from_random_walk(MIMU_RW)
LN200_ACCEL_SD = accel_sd_from_random_walk(LN200_RW)

_H = math.sqrt(0.5)  # Table 1 prints 1/√2 rounded to 0.707
TABLE1_LOCATIONS = (
    (-4.0, 0.0, 0.0),
    (3.0, -2.0, 0.0),
    (3.0, 2.0, 0.0),
    (-3.0, -1.0, 0.0),
    (-3.0, 1.0, 0.0),
    (-2.5, -0.5, 1.0),
    (-2.5, 0.5, 1.0),
    (1.5, -2.0, -1.0),
    (2.0, -2.0, 0.0),
    (1.5, 2.0, -1.0),
    (2.0, 2.0, 0.0),
)
TABLE1_DIRECTIONS = (
    (-1.0, 0.0, 0.0),
    (1.0, 0.0, 0.0),
    (1.0, 0.0, 0.0),
    (0.0, -_H, -_H),
    (0.0, _H, -_H),
    (0.0, -_H, _H),
    (0.0, _H, _H),
    (0.0, -_H, _H),
    (0.0, -_H, -_H),
    (0.0, _H, _H),
    (0.0, _H, -_H),
)
_UNIT_TOL = 1e-3  # accepts Table 1 exactly as printed (|(0, .707, .707)| = 0.99985)


def _scalar(name: str, *, lower: float, strict: bool = False) -> Callable[[Any], Any]:
    """Converter: a finite float ≥ `lower` (> when `strict`); tracers pass unchecked."""
    bound = f"> {lower}" if strict else f">= {lower}"

    def convert(x: Any) -> Any:
        if _traced(x):
            return x
        if isinstance(x, bool) or np.ndim(x) != 0:
            raise ValueError(f"SpacecraftParams.{name} must be a number {bound}; got {x!r}.")
        try:
            v = float(x)
        except (TypeError, ValueError):
            raise ValueError(
                f"SpacecraftParams.{name} must be a number {bound}; got {x!r}."
            ) from None
        if not math.isfinite(v) or v < lower or (strict and v == lower):
            raise ValueError(f"SpacecraftParams.{name} must be a finite number {bound}; got {v}.")
        return v

    return convert


def _array(name: str, shape: tuple[int, ...], *, unit_rows: bool = False) -> Callable:
    """Converter: a finite float64 numpy array of `shape`; rows of norm 1 if `unit_rows`."""

    def convert(x: Any) -> Any:
        if _traced(x):
            return x
        try:
            a = np.array(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(
                f"SpacecraftParams.{name} must be a float array of shape {shape}; got {x!r}."
            ) from None
        if a.shape != shape:
            raise ValueError(
                f"SpacecraftParams.{name} must have shape {shape}; got shape {a.shape}."
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"SpacecraftParams.{name} must be finite; got {a.tolist()}.")
        if unit_rows:
            norms = np.linalg.norm(a, axis=-1)
            bad = np.flatnonzero(np.abs(norms - 1.0) > _UNIT_TOL)
            if bad.size:
                raise ValueError(
                    f"SpacecraftParams.{name} must hold unit vectors; row {int(bad[0])} "
                    f"(thruster_{int(bad[0]) + 1}) has norm {norms[bad[0]]:.6g}."
                )
        a.setflags(write=False)
        return a

    return convert


def _flag(name: str) -> Callable[[Any], bool]:
    def convert(x: Any) -> bool:
        if not isinstance(x, bool | np.bool_):
            raise ValueError(f"SpacecraftParams.{name} must be a bool; got {x!r}.")
        return bool(x)

    return convert


def _sd(name: str, default: float) -> Any:
    return eqx.field(default=default, converter=_scalar(name, lower=0.0))


def _optional_sd(name: str) -> Callable[[Any], Any]:
    """Converter: None, or a σ as `_sd` validates it."""
    convert = _scalar(name, lower=0.0)
    return lambda x: None if x is None else convert(x)


class SpacecraftParams(eqx.Module):
    """The spacecraft of thesis ch. 4 (Tables 1-3), frozen; override with `replace`.

    Attributes (units; thesis source):
        thruster_locations: [11, 3] m, Table 1. Not used by the 3-DOF dynamics.
        thruster_directions: [11, 3] unit *nozzle* directions, Table 1 (0.707 there is
            1/√2 rounded; exact 1/√2 here). Force on the vehicle is `-F · dir`.
        thrust_nominal: 216 N, thrust of an ON thruster (Table 2).
        thrust_sd: 10 N, σ of an ON thruster's thrust (Table 2, Eq. 4.1).
        env_force_sd: 1 N, σ of the environmental force per axis (Table 2, Eq. 4.3).
        mass: 10,000 kg, known and constant (Table 2).
        accel_sd: 0.00212 m/s², σ of each accelerometer axis: MIMU (Tables 2, 3;
            `MIMU_ACCEL_SD` = 0.002121 is the unrounded Eq. 4.27 value).
        accel2_sd: 0.00693 m/s², σ of the second (LN200) accelerometer set, used only
            when `redundant_accel` (§4.4.4; `LN200_ACCEL_SD` = 0.006930 unrounded).
        gps_sd: 1.2 m, σ of each GPS position axis (Table 2, Eq. 4.9).
        temp_off, temp_on: 300 K, 400 K nominal thruster temperature (Eq. 4.10).
        temp_sd: 5 K, σ of each temperature sensor (Table 2).
        cmd_sd: 0 (exact), σ of each *simulated* command read-back, and the σ the
            model assumes for it unless `cmd_model_sd` is set (SPEC §10.3: not in the
            thesis, whose commands are "known perfectly"; a parameter for sweeps).
        cmd_model_sd: None (default: `cmd_sd`), σ the constraint model assumes for each
            command sensor, apart from the simulation. SPEC §10.3's other reading: the
            simulator's commands stay exact unless `cmd_sd` > 0, while the model treats
            the read-back as uncertain by σ `cmd_model_sd`. `model_cmd_sd` is the σ the
            model uses.
        r0, v0: [3] m, m/s, position and velocity at the start of the step.
        dt_vhm: 1 s, one VHM / control / sensor step; the constraint model's integrator
            dt (SPEC §10.5). Static.
        dt_sim: 0.01 s, the simulation's integration step; `dt_vhm / dt_sim` must be
            an integer (`n_substeps`, 100). Static.
        off_thruster_noise: False (default): an OFF thruster produces exactly no thrust,
            F = 0, as physically it does. True: it still carries thrust noise,
            F ~ N(0, thrust_sd²), matching the model's Eq. 4.12 literally, which adds
            `(Fstd d)²` whatever the command (SPEC §10.7). Static.
        redundant_accel: False. True adds a second accelerometer per axis with σ
            `accel2_sd` (§4.4.4); readings accel2_x..z come after `SENSOR_ORDER`.
            Static.
        redraw_forces_per_substep: False (default): thrust and environmental force are
            drawn once per VHM step and held over its `n_substeps` integration steps
            (commands are 1 Hz, Eq. 4.1 draws one thrust per command, and the model's
            integrator Eq. 4.24 assumes one acceleration per step). True redraws both
            at every `dt_sim` substep. Static.

    Scalars are Python floats, arrays read-only float64 numpy arrays; the simulator
    casts them to its dtype. Validation (ValueError naming the field) runs at
    construction on concrete values.
    """

    thruster_locations: np.ndarray = eqx.field(
        default=TABLE1_LOCATIONS, converter=_array("thruster_locations", (N_THRUSTERS, 3))
    )
    thruster_directions: np.ndarray = eqx.field(
        default=TABLE1_DIRECTIONS,
        converter=_array("thruster_directions", (N_THRUSTERS, 3), unit_rows=True),
    )
    thrust_nominal: float = eqx.field(
        default=216.0, converter=_scalar("thrust_nominal", lower=0.0, strict=True)
    )
    thrust_sd: float = _sd("thrust_sd", 10.0)
    env_force_sd: float = _sd("env_force_sd", 1.0)
    mass: float = eqx.field(default=10_000.0, converter=_scalar("mass", lower=0.0, strict=True))
    accel_sd: float = _sd("accel_sd", 0.00212)
    accel2_sd: float = _sd("accel2_sd", 0.00693)
    gps_sd: float = _sd("gps_sd", 1.2)
    temp_off: float = eqx.field(default=300.0, converter=_scalar("temp_off", lower=0.0))
    temp_on: float = eqx.field(default=400.0, converter=_scalar("temp_on", lower=0.0))
    temp_sd: float = _sd("temp_sd", 5.0)
    cmd_sd: float = _sd("cmd_sd", 0.0)
    cmd_model_sd: float | None = eqx.field(default=None, converter=_optional_sd("cmd_model_sd"))
    r0: np.ndarray = eqx.field(default=(0.0, 0.0, 0.0), converter=_array("r0", (3,)))
    v0: np.ndarray = eqx.field(default=(0.0, 0.0, 0.0), converter=_array("v0", (3,)))
    dt_vhm: float = eqx.field(
        default=1.0, static=True, converter=_scalar("dt_vhm", lower=0.0, strict=True)
    )
    dt_sim: float = eqx.field(
        default=0.01, static=True, converter=_scalar("dt_sim", lower=0.0, strict=True)
    )
    off_thruster_noise: bool = eqx.field(
        default=False, static=True, converter=_flag("off_thruster_noise")
    )
    redundant_accel: bool = eqx.field(
        default=False, static=True, converter=_flag("redundant_accel")
    )
    redraw_forces_per_substep: bool = eqx.field(
        default=False, static=True, converter=_flag("redraw_forces_per_substep")
    )

    def __check_init__(self) -> None:
        ratio = self.dt_vhm / self.dt_sim
        if abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ValueError(
                f"SpacecraftParams.dt_sim must divide dt_vhm into whole substeps; "
                f"dt_vhm / dt_sim = {self.dt_vhm} / {self.dt_sim} = {ratio}."
            )

    @property
    def n_substeps(self) -> int:
        """Integration steps per VHM step: dt_vhm / dt_sim (100)."""
        return round(self.dt_vhm / self.dt_sim)

    @property
    def model_cmd_sd(self) -> float:
        """σ the constraint model assumes for a command sensor: `cmd_model_sd`, or
        `cmd_sd` when that is None."""
        return self.cmd_sd if self.cmd_model_sd is None else self.cmd_model_sd

    @property
    def n_sensors(self) -> int:
        """28, or 31 with `redundant_accel`."""
        return len(sensor_names(self))

    def replace(self, **changes: Any) -> SpacecraftParams:
        """A new, validated instance with `changes` applied; unknown names are errors."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ValueError(
                f"SpacecraftParams has no field {unknown[0]!r}; fields: {', '.join(sorted(names))}."
            )
        return dataclasses.replace(self, **changes)


def sensor_names(params: SpacecraftParams) -> tuple[str, ...]:
    """The reading order of `params`' sensors: `SENSOR_ORDER` or `REDUNDANT_SENSOR_ORDER`."""
    return REDUNDANT_SENSOR_ORDER if params.redundant_accel else SENSOR_ORDER


def force_directions(params: SpacecraftParams) -> Array:
    """[11, 3] force on the vehicle per newton of thrust: `-dir` (Eq. 4.2).

    Row i, axis k is the thesis's `d_k` for thruster i + 1 in Eqs. 4.11-4.16.
    Float64 when x64 is enabled, else float32; cast as needed.
    """
    return -jnp.asarray(params.thruster_directions)


def axes_of(params: SpacecraftParams) -> tuple[tuple[int, ...], ...]:
    """For each thruster, the axes (0 = x, 1 = y, 2 = z) its force acts on.

    The nonzero components of its direction: thrusters 1-3 -> (0,), thrusters 4-11
    -> (1, 2); one force node per (thruster, axis), 19 in all (Fig. 16). Plain
    Python; needs concrete params.
    """
    d = np.asarray(params.thruster_directions)
    return tuple(tuple(int(k) for k in np.flatnonzero(np.abs(row) > 1e-12)) for row in d)
