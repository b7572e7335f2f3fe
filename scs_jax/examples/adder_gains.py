"""One adder and two gains, after thesis Figs. 4–7.

    u --[gain_1: ×2]--> m --\
                             [adder]--> s
    w --[gain_2: ×0.5]--> n --/

Sensors at every node. Nominal readings: u = 1, m = 2, w = 16, n = 8, s = 10, so the
propagated values agree everywhere (Fig. 4). An adder fault (its output reads 0 instead
of 10, Fig. 5) makes m, n and s inconsistent; suspending the adder, or the sensor at its
output, restores consistency, and no gain does (Fig. 7): the fault isolates to
{adder, s_sensor}, the boundary superstructure.
"""

from __future__ import annotations

import numpy as np

from ..model import Adder, CompiledModel, Gain, Model, Sensor


def adder_gains(sigma: float = 0.01) -> CompiledModel:
    """The built model; every sensor has standard deviation `sigma`."""
    return Model(
        components=[
            Gain("gain_1", "u", "m", k=2.0),
            Gain("gain_2", "w", "n", k=0.5),
            Adder("adder", ("m", "n"), "s"),
        ],
        sensors=[Sensor(f"{v}_sensor", v, sigma) for v in ("u", "m", "w", "n", "s")],
    ).build()


def adder_gains_readings(adder_output: float = 10.0) -> np.ndarray:
    """[1, 5] noise-free readings (u, m, w, n, s); `adder_output` = 0 is Fig. 5's fault."""
    return np.array([[1.0, 2.0, 16.0, 8.0, adder_output]])
