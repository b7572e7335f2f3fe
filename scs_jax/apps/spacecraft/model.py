"""The spacecraft's constraint model (thesis Fig. 16, Eqs. 4.11–4.26) and its variants.

    command sensors → 11 thrusters → force nodes (the axes each thruster affects: 19)
                                   → temperature nodes (sensed)
    force nodes → 3 dynamics (x, y, z) → accelerations (accelerometers)
    accelerations → 3 integrators → positions (GPS; the three axes also one group)

Node names: command `c1`…`c11`, force `F1x`, `F4y`, …, temperature `T1`…, acceleration
`ax`, `ay`, `az`, position `rx`, `ry`, `rz`. Sensor names and order: `sensor_names(params)`
(the simulator's order). Components: `thruster_1`…, `dynamics_x`…, `integrator_x`….

Force nodes carry the force *on the vehicle* (−F·dir, params' sign convention), in
both the simulator and here (SPEC §10.6).
"""

from __future__ import annotations

import equinox as eqx
import numpy as np
from jax import Array

from ...model import AbstractComponent, CompiledModel, Group, Model, Relation, Sensor
from .params import AXES, N_THRUSTERS, SpacecraftParams, axes_of, force_directions, sensor_names

__all__ = ["Dynamics", "Integrator", "Thruster", "reading_columns", "spacecraft_model"]


class Thruster(AbstractComponent):
    """One thruster: command → force on each affected axis, and → temperature (Eqs. 4.11–4.18).

    d: [n_axes] force-on-vehicle direction components of the affected axes.
    off_noise (SPEC §10.7): False gives process noise (f_sd d)² · cmd², so an OFF
    thruster (cmd 0) carries none; True adds (f_sd d)² whatever the command (Eq. 4.12
    as printed).
    """

    name: str = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)
    d: Array
    f_nom: Array | float
    f_sd: Array | float
    t_off: Array | float
    t_on: Array | float
    off_noise: bool = eqx.field(static=True)
    has_temperature: bool = eqx.field(static=True)

    def relations(self) -> tuple[Relation, ...]:
        (cmd,) = self.inputs
        n_f = len(self.d)
        rels = []
        for k, force in enumerate(self.outputs[:n_f]):
            dk = self.d[k]

            def q_fwd(c, dk=dk):
                scale = 1.0 if self.off_noise else c**2
                return (self.f_sd * dk) ** 2 * scale

            rels.append(Relation((cmd,), force, lambda c, dk=dk: c * self.f_nom * dk, q_fwd))
            rels.append(
                Relation(
                    (force,),
                    cmd,
                    lambda f, dk=dk: f / (self.f_nom * dk),
                    (self.f_sd / self.f_nom) ** 2,
                )
            )
        if self.has_temperature:
            temp = self.outputs[n_f]
            span = self.t_on - self.t_off
            rels.append(Relation((cmd,), temp, lambda c: self.t_off + span * c))
            rels.append(Relation((temp,), cmd, lambda t: (t - self.t_off) / span))
        return tuple(rels)


class Dynamics(AbstractComponent):
    """One axis: a = ΣF / m (Eqs. 4.19–4.21), Q = σ_env² / m²; no reverse (it needs every
    other force).

    With `position=True` (the unsplit dynamics of Fig. 18) it also outputs
    r = r0 + v0 dt + a dt² / 2 from the same forces; r0_var, v0_var (the carried
    values' variances, 0 in a single step) add r0_var + v0_var dt² to its Q.
    """

    name: str = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)
    mass: Array | float
    env_sd: Array | float
    dt: Array | float
    r0: Array | float
    v0: Array | float
    r0_var: Array | float = 0.0
    v0_var: Array | float = 0.0

    def relations(self) -> tuple[Relation, ...]:
        def accel(*f):
            return sum(f) / self.mass

        q_a = (self.env_sd / self.mass) ** 2
        rels = [Relation(self.inputs, self.outputs[0], accel, q_a)]
        if len(self.outputs) == 2:
            half = self.dt**2 / 2
            rels.append(
                Relation(
                    self.inputs,
                    self.outputs[1],
                    lambda *f: self.r0 + self.v0 * self.dt + accel(*f) * half,
                    q_a * half**2 + self.r0_var + self.v0_var * self.dt**2,
                )
            )
        return tuple(rels)


class Integrator(AbstractComponent):
    """r = r0 + v0 dt + a dt² / 2 and a = 2 (r − r0 − v0 dt) / dt² (Eqs. 4.22–4.26).

    r0, v0 are the previous step's estimates (thesis HM_Update): override them per
    trial with `diagnose(..., params={"integrator_x": {"r0": ..., "v0": ...}})`, or
    carry them over a maneuver (`scs_jax.apps.spacecraft.series`). r0_var, v0_var are
    their variances (0: known exactly, the single-step study's reading); they add
    Q = r0_var + v0_var dt² to r, and Q / (dt² / 2)² to the reverse a.
    `reverse=False` drops a = … (Eq. 4.25), so no GPS value reaches the acceleration node.
    """

    name: str = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)
    dt: Array | float
    r0: Array | float
    v0: Array | float
    r0_var: Array | float = 0.0
    v0_var: Array | float = 0.0
    reverse: bool = eqx.field(static=True, default=True)

    def relations(self) -> tuple[Relation, ...]:
        (a,), (r,) = self.inputs, self.outputs
        half = self.dt**2 / 2
        q = self.r0_var + self.v0_var * self.dt**2
        fwd = Relation((a,), r, lambda acc: self.r0 + self.v0 * self.dt + acc * half, q)
        if not self.reverse:
            return (fwd,)
        inv = lambda pos: (pos - self.r0 - self.v0 * self.dt) / half  # noqa: E731
        back = Relation((r,), a, inv, q / half**2)
        return fwd, back


def spacecraft_model(
    params: SpacecraftParams | None = None,
    *,
    temperature_sensors: bool = True,
    split_dynamics: bool = True,
    gps_to_accel: bool = True,
) -> CompiledModel:
    """The built constraint model.

    Args:
        params: the vehicle (default: the thesis's Tables 1–3). `params.redundant_accel`
            adds the LN200 accelerometers (σ `accel2_sd`) beside the MIMU ones on each
            axis (§4.4.4); σ's come from params (`params.replace(temp_sd=…)`).
        temperature_sensors: False is Fig. 17's model: thrusters have no temperature
            output, so no temperature node or sensor (readings keep the simulator's
            order; pass NaN, or drop the columns with `reading_columns`).
        split_dynamics: False is Fig. 18's: one dynamics component per axis outputs both
            acceleration and position (no integrators).
        gps_to_accel: False builds the integrators without their reverse relation
            (Eq. 4.25), the §4.4.4 reading where an acceleration node holds no GPS value.
    """
    p = SpacecraftParams() if params is None else params
    d = np.asarray(force_directions(p))
    axes = axes_of(p)
    comps, sensors = [], []
    for i in range(N_THRUSTERS):
        n = i + 1
        forces = tuple(f"F{n}{AXES[k]}" for k in axes[i])
        temps = (f"T{n}",) if temperature_sensors else ()
        comps.append(
            Thruster(
                name=f"thruster_{n}",
                inputs=(f"c{n}",),
                outputs=forces + temps,
                d=np.array([d[i, k] for k in axes[i]]),
                f_nom=p.thrust_nominal,
                f_sd=p.thrust_sd,
                t_off=p.temp_off,
                t_on=p.temp_on,
                off_noise=p.off_thruster_noise,
                has_temperature=temperature_sensors,
            )
        )
    for k, ax in enumerate(AXES):
        forces = tuple(f"F{i + 1}{ax}" for i in range(N_THRUSTERS) if k in axes[i])
        outs = (f"a{ax}",) if split_dynamics else (f"a{ax}", f"r{ax}")
        comps.append(
            Dynamics(
                name=f"dynamics_{ax}",
                inputs=forces,
                outputs=outs,
                mass=p.mass,
                env_sd=p.env_force_sd,
                dt=p.dt_vhm,
                r0=float(p.r0[k]),
                v0=float(p.v0[k]),
            )
        )
    if split_dynamics:
        for k, ax in enumerate(AXES):
            comps.append(
                Integrator(
                    name=f"integrator_{ax}",
                    inputs=(f"a{ax}",),
                    outputs=(f"r{ax}",),
                    dt=p.dt_vhm,
                    r0=float(p.r0[k]),
                    v0=float(p.v0[k]),
                    reverse=gps_to_accel,
                )
            )
    node_of = {"cmd": "c", "temp": "T"}
    for name in sensor_names(p):
        kind, idx = name.split("_")
        if kind in node_of:
            if kind == "temp" and not temperature_sensors:
                continue
            sigma = p.model_cmd_sd if kind == "cmd" else p.temp_sd
            sensors.append(Sensor(name, f"{node_of[kind]}{idx}", sigma))
        elif kind == "accel":
            sensors.append(Sensor(name, f"a{idx}", p.accel_sd))
        elif kind == "accel2":
            sensors.append(Sensor(name, f"a{idx}", p.accel2_sd))
        else:
            sensors.append(Sensor(name, f"r{idx}", p.gps_sd))
    groups = [Group("gps", ("gps_x", "gps_y", "gps_z"))]
    return Model(comps, sensors, groups).build()


def reading_columns(model: CompiledModel, params: SpacecraftParams | None = None) -> np.ndarray:
    """Indices of the simulator's reading columns that `model`'s sensors read, in order."""
    names = sensor_names(SpacecraftParams() if params is None else params)
    return np.array([names.index(s) for s in model.sensor_names])
