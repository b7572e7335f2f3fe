"""The three-tank system of faultdiagnosistoolbox, at steady state.

Three tanks in series, filled by a pump flow q0 into tank 1; valve i drains tank i
into tank i + 1 (valve 3 to the outside). FDT's model, `Models/ThreeTank_model_sym.py`
(pressures p, flows q):

    V1:  q1 = (p1 − p2) / Rv1 + fV1          T1:  dp1 = (q0 − q1) / CT1 + fT1
    V2:  q2 = (p2 − p3) / Rv2 + fV2          T2:  dp2 = (q1 − q2) / CT2 + fT2
    V3:  q3 = p3 / Rv3 + fV3                 T3:  dp3 = (q2 − q3) / CT3 + fT3
    y1 = p1,   y2 = q2,   y3 = q0

At steady state (dp = 0) a tank's balance says its outflow equals its inflow, and a
fault fT_i of the balance is a bias on the outflow (q_i = q_{i−1} + CT_i fT_i): the
capacities CT drop out. One scs component per FDT equation, so that FDT's fault of an
equation is the suspension of that component:

    V1: Function (p1, p2) -> q1, reverses p1 = p2 + Rv1 q1 and p2 = p1 − Rv1 q1
    V2: Function (p2, p3) -> q2, reverses p2 = p3 + Rv2 q2 and p3 = p2 − Rv2 q2
    V3: Function p3 -> q3,       reverse  p3 = Rv3 q3
    T1: q0 -> q1, T2: q1 -> q2, T3: q2 -> q3 (outflow = inflow), each with its reverse
    sensors y1 at p1, y2 at q2, y3 at q0

With every reverse, the one-pass propagation graph has loops, e.g. V1 (p1, p2 -> q1)
=> T2 (q1 -> q2) => V2 (q2, p3 -> p2) => V1. `three_tank_model(cut=True)` drops the
reverses a user drops today to build it (see `_CUT`).

Values: FDT's own three-tank study (`Examples/ThreeTank/ThreeTank_analysis.py` of the
FDT repository) uses Rv1 = Rv2 = Rv3 = 1, CT = 1, a p1 set point around 1 and noise
σ = 0.01 on p1 and q2. We take the steady state at p1 = 1: q0 = q1 = q2 = q3 = 1/3,
p2 = 2/3, p3 = 1/3, and σ = 0.01 on all three sensors (FDT leaves q0 noise-free; an
exact pump-flow reading would make y3 an exact row).
"""

from __future__ import annotations

import numpy as np

from ..model import CompiledModel, Function, Model, Relation, Sensor

__all__ = ["SENSORS", "three_tank_model", "three_tank_nominal", "three_tank_readings"]

SENSORS = ("y1", "y2", "y3")  # at p1, q2, q0
_NODE = {"y1": "p1", "y2": "q2", "y3": "q0"}

# Reverse relations the hand-cut model keeps, by component. With the forwards fixed
# (pressures -> valve flows, inflow -> outflow), every loop runs through one of four
# reverses: V3's (q3 -> p3 closes V2 => T3 => V3 => V2), V2's into p2 (closes V1 => T2
# => V2 => V1), T2's (q2 -> q1 closes V1 => V2 => T2 => V1 through p2) and T3's (q3 ->
# q2 closes V2 => V3 => T3 => V2 through p3). Dropping those four leaves pressures
# pushed down from y1 (p2 = p1 − Rv1 q1, p3 = p2 − Rv2 q2) and flows pushed
# downstream from y3, checked at q2 (T2 against y2) and at q3 (V3 against T3).
_CUT = {"V1": ("p1", "p2"), "V2": ("p3",), "V3": (), "T1": ("q0",), "T2": (), "T3": ()}


def _valve(name, up, down, flow, rv, q, keep):
    """Valve: flow = (p_up − p_down) / Rv, with the reverses into `keep`."""
    if down is None:
        rev = {up: Relation((flow,), up, lambda f: rv * f)}
        return Function(name, (up,), (flow,), lambda p: p / rv, q=q, reverse=_pick(rev, keep))
    rev = {
        up: Relation((flow, down), up, lambda f, pd: pd + rv * f),
        down: Relation((flow, up), down, lambda f, pu: pu - rv * f),
    }
    return Function(
        name, (up, down), (flow,), lambda pu, pd: (pu - pd) / rv, q=q, reverse=_pick(rev, keep)
    )


def _tank(name, inflow, outflow, q, keep):
    """Tank at steady state: outflow = inflow (its balance dp = (in − out) / CT = 0)."""
    rev = {inflow: Relation((outflow,), inflow, lambda o: o)}
    return Function(name, (inflow,), (outflow,), lambda i: i, q=q, reverse=_pick(rev, keep))


def _pick(rev, keep):
    return [rev[k] for k in rev if keep is None or k in keep]


def three_tank_model(
    cut: bool = False,
    *,
    rv: tuple[float, float, float] = (1.0, 1.0, 1.0),
    sigma: tuple[float, float, float] = (0.01, 0.01, 0.01),
    q_valve: float = 0.0,
    q_tank: float = 0.0,
) -> CompiledModel:
    """The steady-state three-tank model, built.

    Args:
        cut: drop the reverse relations listed in `_CUT` so that the one-pass graph is
            acyclic (builds with a one-pass-only `build`); False: every reverse.
        rv: valve resistances Rv1..Rv3 [pressure / flow].
        sigma: σ of sensors y1 (p1), y2 (q2), y3 (q0).
        q_valve, q_tank: process-noise variances of the valve and tank relations.

    The resistances are constants of the relations (not array fields), so they cannot be
    overridden per trial with `params`: build another model to change them.

    Objects: components V1, V2, V3, T1, T2, T3, then sensors y1, y2, y3.
    """
    keep = _CUT if cut else dict.fromkeys(_CUT)
    r1, r2, r3 = (float(r) for r in rv)
    comps = [
        _valve("V1", "p1", "p2", "q1", r1, q_valve, keep["V1"]),
        _valve("V2", "p2", "p3", "q2", r2, q_valve, keep["V2"]),
        _valve("V3", "p3", None, "q3", r3, q_valve, keep["V3"]),
        _tank("T1", "q0", "q1", q_tank, keep["T1"]),
        _tank("T2", "q1", "q2", q_tank, keep["T2"]),
        _tank("T3", "q2", "q3", q_tank, keep["T3"]),
    ]
    sensors = [Sensor(s, _NODE[s], float(sd)) for s, sd in zip(SENSORS, sigma, strict=True)]
    return Model(comps, sensors, nodes=("p1", "p2", "p3", "q0", "q1", "q2", "q3")).build()


def three_tank_nominal(
    p1: float = 1.0, *, rv: tuple[float, float, float] = (1.0, 1.0, 1.0)
) -> np.ndarray:
    """Noise-free steady-state readings [3] (y1 = p1, y2 = q2, y3 = q0) at tank-1 pressure p1.

    Steady state: every flow equals q0 = p1 / (Rv1 + Rv2 + Rv3).
    """
    flow = p1 / float(sum(rv))
    return np.array([p1, flow, flow])


def three_tank_readings(
    rng: np.random.Generator,
    n_trials: int,
    *,
    p1: float = 1.0,
    rv: tuple[float, float, float] = (1.0, 1.0, 1.0),
    sigma: tuple[float, float, float] = (0.01, 0.01, 0.01),
) -> np.ndarray:
    """[n_trials, 3] nominal noisy readings: the steady state plus N(0, σ²) per sensor."""
    nominal = three_tank_nominal(p1, rv=rv)
    return nominal + rng.normal(0.0, 1.0, (n_trials, 3)) * np.asarray(sigma, dtype=float)
