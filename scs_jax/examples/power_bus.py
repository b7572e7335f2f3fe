"""A 28 V DC power bus: a regulated source, Kirchhoff's current law, three resistive loads.

    source --i_src--> (bus, v_bus) --i_1--> load_1 (R1)
                                   --i_2--> load_2 (R2)
                                   --i_3--> load_3 (R3)

Equations (one scs component each, so that a fault of the equation is the suspension
of that component):

    source:  i_src = (E − v_bus) / R_s        a 28 V regulator with output resistance R_s
                                              (its droop), reverse v_bus = E − R_s i_src
    kcl:     i_src = i_1 + i_2 + i_3          Kirchhoff's current law at the bus node
                                              (an `Adder`: every reverse i_k = i_src − …)
    load_k:  i_k = v_bus / R_k                Ohm's law (a `Gain`, reverse v_bus = R_k i_k)

Sensors: bus voltage `v_sensor` (v_bus), source current `i_src_sensor`, load-1 current
`i_1_sensor`.

With every reverse the one-pass graph loops, e.g. load_1 (i_1 -> v_bus) => load_2
(v_bus -> i_2) => kcl (i_src, i_2, i_3 -> i_1) => load_1, and source (i_src -> v_bus)
=> load_1 (v_bus -> i_1) => kcl (-> i_src) => source. `power_bus_model(cut=True)`
keeps only the forwards of `source` and `kcl` (the loads' reverses stay: their
currents have no other writer once kcl's reverses are gone).

Values (chosen, typical of a small spacecraft or aircraft 28 V bus): E = 28 V,
R_s = 0.02 Ω, loads of 10 A, 5 A and 2 A at 28 V (R = 2.8, 5.6, 14 Ω); at steady state
v_bus = E / (1 + R_s Σ 1/R_k) ≈ 27.66 V and i_src ≈ 16.8 A. Sensor σ: 0.05 V, 0.05 A,
0.02 A.
"""

from __future__ import annotations

import numpy as np

from ..model import Adder, CompiledModel, Function, Gain, Linear, Model, Relation, Sensor

__all__ = ["SENSORS", "power_bus_model", "power_bus_nominal", "power_bus_readings"]

SENSORS = ("v_sensor", "i_src_sensor", "i_1_sensor")  # at v_bus, i_src, i_1
_NODE = {"v_sensor": "v_bus", "i_src_sensor": "i_src", "i_1_sensor": "i_1"}
_LOADS = ("i_1", "i_2", "i_3")


def power_bus_model(
    cut: bool = False,
    *,
    e: float = 28.0,
    r_s: float = 0.02,
    r_loads: tuple[float, float, float] = (2.8, 5.6, 14.0),
    sigma: tuple[float, float, float] = (0.05, 0.05, 0.02),
    q: float = 0.0,
) -> CompiledModel:
    """The power bus, built.

    Args:
        cut: drop the reverses of `source` and `kcl` so that the one-pass graph is
            acyclic; False: every reverse.
        e: regulator set point [V]. r_s: its output resistance [Ω].
        r_loads: load resistances R1..R3 [Ω].
        sigma: σ of v_sensor [V], i_src_sensor [A], i_1_sensor [A].
        q: process-noise variance of every forward relation.

    Objects: components source, kcl, load_1, load_2, load_3, then the three sensors.
    """
    e, r_s = float(e), float(r_s)
    reverse = () if cut else (Relation(("i_src",), "v_bus", lambda i: e - r_s * i),)
    source = Function(
        "source", ("v_bus",), ("i_src",), lambda v: (e - v) / r_s, q=q, reverse=reverse
    )
    kcl = (
        Linear("kcl", _LOADS, ("i_src",), np.ones((1, 3)), q=q, reverse=False)
        if cut
        else Adder("kcl", _LOADS, "i_src", q=q)
    )
    loads = [
        Gain(f"load_{k + 1}", "v_bus", node, k=1.0 / float(r), q=q)
        for k, (node, r) in enumerate(zip(_LOADS, r_loads, strict=True))
    ]
    sensors = [Sensor(s, _NODE[s], float(sd)) for s, sd in zip(SENSORS, sigma, strict=True)]
    return Model([source, kcl, *loads], sensors, nodes=("v_bus", "i_src", *_LOADS)).build()


def power_bus_nominal(
    *, e: float = 28.0, r_s: float = 0.02, r_loads: tuple[float, float, float] = (2.8, 5.6, 14.0)
) -> np.ndarray:
    """Noise-free steady-state readings [3]: v_bus, i_src, i_1."""
    g = 1.0 / np.asarray(r_loads, dtype=float)
    v = e / (1.0 + r_s * g.sum())
    return np.array([v, v * g.sum(), v * g[0]])


def power_bus_readings(
    rng: np.random.Generator,
    n_trials: int,
    *,
    sigma: tuple[float, float, float] = (0.05, 0.05, 0.02),
    **nominal: float | tuple[float, float, float],
) -> np.ndarray:
    """[n_trials, 3] nominal noisy readings: the steady state plus N(0, σ²) per sensor.

    `nominal` goes to `power_bus_nominal` (e, r_s, r_loads).
    """
    z = power_bus_nominal(**nominal)
    return z + rng.normal(0.0, 1.0, (n_trials, 3)) * np.asarray(sigma, dtype=float)
