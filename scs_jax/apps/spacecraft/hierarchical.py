"""A hierarchical spacecraft (thesis Fig. 16, §2.2.3): each thruster a subsystem with a
valve and a chamber, and faults injected inside them.

    h = hierarchical_spacecraft(params)                    # a CompiledHierarchy
    faults = concat_inside(valve_stuck(500, 5), chamber_failed(500, 5))
    readings = simulate_hierarchical(params, key, faults)  # [1000, len(h.sensor_names)]
    d = diagnose_hierarchy(h, readings, pfa=0.01)
    d.suspect_names(0)                                     # e.g. ["thruster_5/valve"]

Top level: Fig. 16's model exactly (`spacecraft_model(params)`), whose `Thruster`
components (command → force on each axis, → temperature) are the subsystems' aggregate
constraints.

Inside thruster i (sub-model nodes in brackets, bound to the top model's):

    [cmd] = c_i --valve: p = cmd--> [p] --chamber--> [F…] = F_i…  (F = p·f_nom·d)
                                          `-------> [T] = T_i    (T = T_off + (T_on − T_off)·p)

- `p` is the chamber pressure in units of its nominal value (1 with the valve open,
  0 closed): the valve's state as the chamber sees it. The valve is a `Gain` ×1 (no
  process noise: a valve is open or closed), and the chamber is a `Thruster` reading
  p where the top level's reads the command, so the composition valve ∘ chamber is the
  top-level thruster exactly (same forces, temperature and process noise).
- Sensors inside: "cmd" (the top level's `cmd_i`, shared), "temp" (`temp_i`, shared),
  both at ports, and one internal chamber-pressure sensor "pressure" at p, σ
  `pressure_sd` (default 0.01: 1 % of nominal), reading column
  "thruster_i/pressure". The force ports carry no sensor (none exists at the top
  either): the sub-model checks the valve and the chamber against the command, the
  temperature and the pressure only, and the top level's dynamics and accelerometers
  stay outside it.

Simulation (`simulate_hierarchical`): the top level's readings are the simulator's
(`simulate_keys`, `sensor_names(params)` order); the pressure readings are the valve
state plus N(0, pressure_sd²) plus any pressure bias. Trial t uses only keys[t]
(pressure noise from `jax.random.fold_in(keys[t], 1)`), so chunked simulation with the
matching keys equals one call. Inside faults (`InsideFaults`, one batch can mix them):

- valve stuck closed (`valve_stuck`): the simulator's `stuck_off` (no thrust,
  temperature T_off) and the pressure reads 0: the existing thruster stuck-off fault,
  placed in the valve.
- chamber failure (`chamber_failed`): the valve opens as commanded, so the pressure
  reads nominal (the command), but the chamber produces no thrust and no heat: the
  forces and temperature come from a stuck-off simulation.
- pressure-sensor bias (`pressure_bias`): an internal sensor fault, invisible to the
  top level (the hierarchy cannot descend for it; the flat model can isolate it).

Every maneuver commands all thrusters ON, as `faults.no_fault` does (§4.2).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ...hierarchy import CompiledHierarchy, Hierarchy, Subsystem
from ...model import CompiledModel, Gain, Group, Model, Sensor
from .faults import Faults, no_fault, thruster_index, thruster_stuck_off
from .faults import concat as concat_faults
from .model import Thruster, spacecraft_model
from .params import N_THRUSTERS, THRUSTER_NAMES, SpacecraftParams, sensor_names
from .simulator import simulate_keys

__all__ = [
    "PRESSURE_SD",
    "InsideFaults",
    "chamber_failed",
    "concat_inside",
    "faulty_parts",
    "hierarchical_spacecraft",
    "no_inside_fault",
    "pressure_bias",
    "simulate_hierarchical",
    "thruster_inside",
    "valve_stuck",
]

PRESSURE_SD = 0.01
"""σ of the chamber-pressure sensors, in units of the nominal pressure."""


def thruster_inside(top_thruster: Thruster, pressure_sd: float, cmd_sd: float, temp_sd: float):
    """The sub-model of one top-level `Thruster`: (Model, ports, shared)."""
    n_f = len(top_thruster.d)
    forces = tuple(f"F{top_thruster.outputs[k][-1]}" for k in range(n_f))  # "Fx", "Fy", …
    chamber = Thruster(
        name="chamber",
        inputs=("p",),
        outputs=(*forces, "T"),
        d=top_thruster.d,
        f_nom=top_thruster.f_nom,
        f_sd=top_thruster.f_sd,
        t_off=top_thruster.t_off,
        t_on=top_thruster.t_on,
        off_noise=top_thruster.off_noise,
        has_temperature=True,
    )
    model = Model(
        [Gain("valve", "cmd", "p", 1.0), chamber],
        [Sensor("cmd", "cmd", cmd_sd), Sensor("temp", "T", temp_sd)]
        + [Sensor("pressure", "p", pressure_sd)],
    )
    ports = dict(
        zip(("cmd", *forces, "T"), top_thruster.inputs + top_thruster.outputs, strict=True)
    )
    i = top_thruster.name.split("_")[1]
    return model, ports, {"cmd": f"cmd_{i}", "temp": f"temp_{i}"}


def _declared(model: CompiledModel):
    sensors = [
        Sensor(n, model.node_names[k], float(s))
        for n, k, s in zip(model.sensor_names, model.sensor_node, model.sensor_sigma, strict=True)
    ]
    groups = [
        Group(g, tuple(model.object_names[i] for i in members))
        for g, members in zip(model.group_names, model.group_members, strict=True)
    ]
    return list(model.components), sensors, groups


def hierarchical_spacecraft(
    params: SpacecraftParams | None = None, *, pressure_sd: float = PRESSURE_SD
) -> CompiledHierarchy:
    """Fig. 16's model with each thruster a subsystem (valve, chamber, pressure sensor).

    Readings: `sensor_names(params)`, then "thruster_1/pressure" … "thruster_11/pressure".
    """
    p = SpacecraftParams() if params is None else params
    top = spacecraft_model(p)
    comps, sensors, groups = _declared(top)
    subsystems = []
    for c in comps:
        if isinstance(c, Thruster):
            model, ports, shared = thruster_inside(c, pressure_sd, p.cmd_sd, p.temp_sd)
            subsystems.append(Subsystem(c, model, ports, shared))
    return Hierarchy(comps, sensors, groups, subsystems).build()


class InsideFaults(eqx.Module):
    """Faults of n trials, inside the thrusters too (numpy arrays).

    faults: the top-level simulator's `Faults` (a valve stuck or a failed chamber is a
        `stuck_off` there: no thrust, no heat).
    chamber: [n, 11] bool, the chamber failed with the valve working (the pressure
        reads the commanded state).
    pressure_bias: [n, 11] bias on the pressure readings (units of nominal pressure).
    """

    faults: Faults
    chamber: np.ndarray
    pressure_bias: np.ndarray

    def __check_init__(self) -> None:
        shape = (self.faults.n_trials, N_THRUSTERS)
        for field in ("chamber", "pressure_bias"):
            if np.shape(getattr(self, field)) != shape:
                raise ValueError(
                    f"InsideFaults.{field} must have shape {shape}; "
                    f"got {np.shape(getattr(self, field))}."
                )

    @property
    def n_trials(self) -> int:
        return self.faults.n_trials


def _inside(faults: Faults, chamber=None, bias=None) -> InsideFaults:
    shape = (faults.n_trials, N_THRUSTERS)
    chamber = np.zeros(shape, bool) if chamber is None else chamber
    return InsideFaults(faults, chamber, np.zeros(shape) if bias is None else bias)


def no_inside_fault(n: int, params: SpacecraftParams | None = None) -> InsideFaults:
    """n healthy trials, all thrusters commanded ON."""
    return _inside(no_fault(n, sensors=sensor_names(params or SpacecraftParams())))


def valve_stuck(
    n: int, thruster: int | str, params: SpacecraftParams | None = None
) -> InsideFaults:
    """n trials with `thruster`'s valve stuck closed (pressure 0, no thrust, no heat)."""
    names = sensor_names(params or SpacecraftParams())
    return _inside(thruster_stuck_off(n, thruster, sensors=names))


def chamber_failed(
    n: int, thruster: int | str, params: SpacecraftParams | None = None
) -> InsideFaults:
    """n trials with `thruster`'s chamber failed: valve open, nominal pressure, no
    thrust, no heat."""
    names = sensor_names(params or SpacecraftParams())
    chamber = np.zeros((n, N_THRUSTERS), bool)
    chamber[:, thruster_index(thruster)] = True
    return _inside(thruster_stuck_off(n, thruster, sensors=names), chamber)


def pressure_bias(
    n: int, thruster: int | str, bias: float, params: SpacecraftParams | None = None
) -> InsideFaults:
    """n healthy trials whose `thruster`'s pressure sensor reads `bias` too high."""
    if not np.isfinite(bias):
        raise ValueError(f"A pressure bias must be finite; got {bias!r}.")
    b = np.zeros((n, N_THRUSTERS))
    b[:, thruster_index(thruster)] = bias
    return _inside(no_fault(n, sensors=sensor_names(params or SpacecraftParams())), None, b)


def concat_inside(*batches: InsideFaults) -> InsideFaults:
    """One batch holding the trials of `batches` in order."""
    if not batches:
        raise ValueError("concat_inside needs at least one InsideFaults batch.")
    return InsideFaults(
        concat_faults(*(b.faults for b in batches)),
        np.concatenate([b.chamber for b in batches]),
        np.concatenate([b.pressure_bias for b in batches]),
    )


def faulty_parts(inside: InsideFaults) -> list[tuple[str, ...]]:
    """Per trial, the faulty parts as hierarchy paths: "thruster_5/valve",
    "thruster_5/chamber", "thruster_5/pressure", biased top-level sensors by name."""
    f = inside.faults
    off = np.asarray(f.stuck_off)
    out = []
    for t in range(inside.n_trials):
        parts = []
        for i in range(N_THRUSTERS):
            if inside.chamber[t, i]:
                parts.append(f"{THRUSTER_NAMES[i]}/chamber")
            elif off[t, i] or f.stuck_on[t, i]:
                parts.append(f"{THRUSTER_NAMES[i]}/valve")
            if inside.pressure_bias[t, i] != 0:
                parts.append(f"{THRUSTER_NAMES[i]}/pressure")
        parts += [f.sensor_names[j] for j in np.flatnonzero(f.sensor_bias[t])]
        out.append(tuple(parts))
    return out


@functools.partial(jax.jit, static_argnames=("dtype",))
def _pressure(keys, valve, bias, sd, dtype):
    z = jax.vmap(lambda k: jax.random.normal(jax.random.fold_in(k, 1), (N_THRUSTERS,), dtype))(keys)
    return valve.astype(dtype) + jnp.asarray(sd, dtype) * z + bias.astype(dtype)


def simulate_hierarchical(
    params: SpacecraftParams,
    keys: Array,
    inside: InsideFaults,
    *,
    pressure_sd: float = PRESSURE_SD,
    dtype: jnp.dtype = jnp.float32,
) -> np.ndarray:
    """[n, n_sensors + 11] readings in `hierarchical_spacecraft(params).sensor_names`
    order: the simulator's, then each thruster's chamber pressure (module docstring).

    keys: [n] typed or [n, 2] raw keys (`jax.random.split(key, n)`), one per trial.
    """
    if not isinstance(inside, InsideFaults):
        raise ValueError(f"inside must be InsideFaults (e.g. valve_stuck(n, 5)); got {inside!r}.")
    sim = simulate_keys(params, keys, inside.faults, dtype=dtype)
    valve = np.where(inside.chamber, np.asarray(inside.faults.commands), np.asarray(sim.on))
    pressure = _pressure(
        keys, jnp.asarray(valve), jnp.asarray(inside.pressure_bias), pressure_sd, dtype
    )
    return np.concatenate([np.asarray(sim.readings), np.asarray(pressure)], axis=1)
