"""AC power-grid state estimation as an scs_jax model: the global mode's WLS and χ² test
are the classic estimator's (Schweppe; Abur & Expósito, *Power System State Estimation*,
2004), and its normalized residuals are the largest-normalized-residual test's.

States: each bus's voltage magnitude V_i and angle θ_i (per unit, radians), the slack
bus's angle fixed at 0 (the reference). Each measured quantity is a node written by an
exact relation of the states (q = 0; one component per measured bus or branch, whose
admittances are array fields, so buses of one degree and branches of one kind are one
relation family: the kernels trace each shape once) and read by one sensor:

    bus injection   S_i = V_i e^{jθ_i} · conj(Σ_k Y_ik V_k e^{jθ_k})     P_i, Q_i
    branch flow     S_f = V_f e^{jθ_f} · conj(Y_ff V_f e^{jθ_f} + Y_ft V_t e^{jθ_t})  (from side)
                    S_t = V_t e^{jθ_t} · conj(Y_tf V_f e^{jθ_f} + Y_tt V_t e^{jθ_t})  (to side)

(in the components, the same in real arithmetic) with the π model of a branch (series
r + jx, total charging b, off-nominal tap τ and phase shift φ at the from side, as MATPOWER
and pandapower write it):
y = 1/(r + jx), Y_ff = (y + jb/2)/τ², Y_ft = −y/(τ e^{−jφ}), Y_tf = −y/(τ e^{jφ}),
Y_tt = y + jb/2; and a bus shunt g + jb adds to Y_ii. Powers are injections
(generation positive), per unit of the system base.

    grid = Grid(n_buses=3, branches=[Branch(0, 1, 0.01, 0.1), Branch(1, 2, 0.02, 0.2)])
    model = ac_grid_model(grid, [("v", 0, 0.004), ("p", 1, 0.01), ("pf", 0, 0.008), ...])

Measurement kinds: "v" (a bus's V), "p"/"q" (a bus's injection), "pf"/"qf" and "pt"/"qt"
(a branch's flow at its from or to side, into the branch). Sensors are named
`{kind}_{element}` (e.g. "pf_7"), in the order given: the readings' columns.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..model import AbstractComponent, CompiledModel, Model, Relation, Sensor

__all__ = ["Branch", "BranchFlow", "BusInjection", "Grid", "ac_grid_model", "admittance", "measure"]


class Branch(NamedTuple):
    """A line or transformer, per unit: from bus, to bus, r, x, total charging b, tap
    ratio (1: none) and phase shift [degrees] at the from side."""

    f: int
    t: int
    r: float
    x: float
    b: float = 0.0
    tap: float = 1.0
    shift: float = 0.0


class Grid(NamedTuple):
    """Buses 0..n_buses−1, branches, bus shunts g + jb (per unit at V = 1), slack bus."""

    n_buses: int
    branches: Sequence[Branch]
    shunt: Sequence[complex] = ()
    slack: int = 0


def _branch_y(br: Branch) -> tuple[complex, complex, complex, complex]:
    y = 1.0 / complex(br.r, br.x)
    tau = (br.tap or 1.0) * np.exp(1j * np.deg2rad(br.shift))
    yff = (y + 0.5j * br.b) / abs(tau) ** 2
    return yff, -y / np.conj(tau), -y / tau, y + 0.5j * br.b


def admittance(grid: Grid) -> np.ndarray:
    """The bus admittance matrix Y [n_buses, n_buses] (complex, per unit)."""
    Y = np.zeros((grid.n_buses, grid.n_buses), complex)
    for br in grid.branches:
        yff, yft, ytf, ytt = _branch_y(br)
        Y[br.f, br.f] += yff
        Y[br.f, br.t] += yft
        Y[br.t, br.f] += ytf
        Y[br.t, br.t] += ytt
    for i, sh in enumerate(grid.shunt):
        Y[i, i] += sh
    return Y


def measure(grid: Grid, kind: str, element: int, v, th) -> float:
    """A measured quantity at voltages v, angles th [n_buses] (NumPy, complex phasors:
    the reference the components' relations are checked against)."""
    v, th = np.asarray(v, float), np.asarray(th, float)
    if kind == "v":
        return float(v[element])
    e = v * np.exp(1j * th)
    if kind in ("p", "q"):
        s = e[element] * np.conj(admittance(grid)[element] @ e)
    else:
        br = grid.branches[element]
        yff, yft, ytf, ytt = _branch_y(br)
        ef, et = e[br.f], e[br.t]
        s = (
            ef * np.conj(yff * ef + yft * et)
            if kind[1] == "f"
            else et * np.conj(ytf * ef + ytt * et)
        )
    return float(s.real if kind[0] == "p" else s.imag)


_KINDS = ("v", "p", "q", "pf", "qf", "pt", "qt")


def _angles(angled, values):
    """θ for each bus: the inputs after the magnitudes, 0 for the slack."""
    it = iter(values)
    zero = jnp.zeros_like(values[0]) if values else 0.0
    return [next(it) if a else zero for a in angled]


class BusInjection(AbstractComponent):
    """P_i and/or Q_i of one bus from the V (then θ, the slack's omitted) of the buses
    its admittance row reaches: P_i + jQ_i = V_i Σ_k V_k (G_ik − jB_ik) e^{j(θ_i − θ_k)}."""

    name: str = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)
    kinds: tuple[str, ...] = eqx.field(static=True)
    here: int = eqx.field(static=True)  # the bus's position among its row's buses
    angled: tuple[bool, ...] = eqx.field(static=True)  # buses with an angle input
    g: Array  # [n] Re Y_ik over the row's buses
    b: Array  # [n] Im Y_ik

    def _power(self, kind, *x):
        n = len(self.angled)
        v, th = jnp.stack(x[:n]), jnp.stack(_angles(self.angled, x[n:]))
        d = th[self.here] - th
        g, b = self.g.astype(v.dtype), self.b.astype(v.dtype)
        if kind == "p":
            return v[self.here] * jnp.sum(v * (g * jnp.cos(d) + b * jnp.sin(d)))
        return v[self.here] * jnp.sum(v * (g * jnp.sin(d) - b * jnp.cos(d)))

    def relations(self):
        return tuple(
            Relation(self.inputs, out, lambda *x, k=k: self._power(k, *x))
            for k, out in zip(self.kinds, self.outputs, strict=True)
        )


class BranchFlow(AbstractComponent):
    """P and/or Q into a branch at its from or to side, from (V_f, V_t, θ_f, θ_t) (the
    slack's angle omitted): S_f = conj(Y_ff) V_f² + conj(Y_ft) V_f V_t e^{j(θ_f − θ_t)},
    S_t likewise with (Y_tt, Y_tf) and the angles swapped."""

    name: str = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)
    kinds: tuple[str, ...] = eqx.field(static=True)
    angled: tuple[bool, ...] = eqx.field(static=True)  # (from, to) have an angle input
    y: Array  # [8] Re, Im of Y_ff, Y_ft, Y_tt, Y_tf

    def _flow(self, kind, vf, vt, *angles):
        thf, tht = _angles(self.angled, angles) if angles else (0.0, 0.0)
        y = self.y.astype(vf.dtype)
        if kind[1] == "f":
            (gs, bs, gm, bm), v1, v2, d = y[:4], vf, vt, thf - tht
        else:
            (gs, bs, gm, bm), v1, v2, d = y[4:], vt, vf, tht - thf
        if kind[0] == "p":
            return gs * v1**2 + v1 * v2 * (gm * jnp.cos(d) + bm * jnp.sin(d))
        return -bs * v1**2 + v1 * v2 * (gm * jnp.sin(d) - bm * jnp.cos(d))

    def relations(self):
        return tuple(
            Relation(self.inputs, out, lambda *x, k=k: self._flow(k, *x))
            for k, out in zip(self.kinds, self.outputs, strict=True)
        )


def _node(kind: str, element: int) -> str:
    if kind == "v":
        return f"V{element}"
    return f"{kind.upper()}{element}" if len(kind) == 1 else f"{kind[0].upper()}{kind[1]}{element}"


def ac_grid_model(grid: Grid, measurements: Sequence[tuple[str, int, float]]) -> CompiledModel:
    """The grid with `measurements` (kind, element, σ per unit), built.

    Nodes V{i} and th{i} (the slack's angle is no node: 0), and per measured bus or
    branch its quantities P{i}, Q{i}, Pf{b}, Qf{b}, Pt{b}, Qt{b}; components bus_{i}
    (`BusInjection`) and branch_{b} (`BranchFlow`), exact, write them."""
    n = grid.n_buses
    Y = admittance(grid)
    seen: dict[tuple[str, int], float] = {}
    for kind, element, sigma in measurements:
        if kind not in _KINDS:
            raise ValueError(f"ac_grid_model: unknown measurement kind {kind!r}; use {_KINDS}.")
        limit = n if kind in ("v", "p", "q") else len(grid.branches)
        if not 0 <= int(element) < limit:
            raise ValueError(
                f"ac_grid_model: {kind}_{element}: element out of range 0..{limit - 1}."
            )
        if (kind, int(element)) in seen:
            raise ValueError(f"ac_grid_model: {kind}_{element} is measured twice.")
        seen[(kind, int(element))] = float(sigma)

    def states(buses):
        return tuple(f"V{i}" for i in buses) + tuple(f"th{i}" for i in buses if i != grid.slack)

    components = []
    for i in range(n):
        kinds = tuple(k for k in ("p", "q") if (k, i) in seen)
        if kinds:
            buses = sorted({i, *np.flatnonzero(Y[i] != 0).tolist()})
            row = Y[i, buses]
            components.append(
                BusInjection(
                    f"bus_{i}",
                    states(buses),
                    tuple(_node(k, i) for k in kinds),
                    kinds,
                    buses.index(i),
                    tuple(b != grid.slack for b in buses),
                    jnp.asarray(row.real),
                    jnp.asarray(row.imag),
                )
            )
    for e, br in enumerate(grid.branches):
        kinds = tuple(k for k in ("pf", "qf", "pt", "qt") if (k, e) in seen)
        if kinds:
            yff, yft, ytf, ytt = _branch_y(br)
            y = np.array(
                [yff.real, yff.imag, yft.real, yft.imag, ytt.real, ytt.imag, ytf.real, ytf.imag]
            )
            angled = (br.f != grid.slack, br.t != grid.slack)
            inputs = (f"V{br.f}", f"V{br.t}") + tuple(
                f"th{b}" for b, a in zip((br.f, br.t), angled, strict=True) if a
            )
            outputs = tuple(_node(k, e) for k in kinds)
            components.append(
                BranchFlow(f"branch_{e}", inputs, outputs, kinds, angled, jnp.asarray(y))
            )
    sensors = [Sensor(f"{k}_{e}", _node(k, e), float(sd)) for k, e, sd in measurements]
    nodes = states(range(n)) + tuple(o for c in components for o in c.outputs)
    return Model(components, sensors, nodes=nodes).build()
