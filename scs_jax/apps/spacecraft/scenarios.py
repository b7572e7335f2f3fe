"""Samplers that feed the Monte Carlo harness with simulated spacecraft trials."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ...model import CompiledModel
from ...montecarlo import Trials
from .faults import Faults, faulty_objects
from .model import reading_columns
from .params import SpacecraftParams
from .simulator import simulate_keys

__all__ = ["sampler"]


def _slice(faults: Faults, index: np.ndarray) -> Faults:
    return Faults(
        stuck_off=np.asarray(faults.stuck_off)[index],
        stuck_on=np.asarray(faults.stuck_on)[index],
        sensor_bias=np.asarray(faults.sensor_bias)[index],
        commands=np.asarray(faults.commands)[index],
        sensor_names=faults.sensor_names,
    )


def sampler(model: CompiledModel, params: SpacecraftParams, faults: Faults, *, dtype=jnp.float32):
    """`sampler(keys, index) -> Trials` for `montecarlo.run`: trial t simulates with key t
    and fault row t of `faults`, and reads the columns `model`'s sensors read.

    The faulty objects of a trial are its stuck thrusters and biased sensors; a biased
    sensor that `model` lacks (e.g. a temperature sensor of Fig. 17's model) leaves the
    trial nominal for scoring.
    """
    cols = reading_columns(model, params)
    names = faulty_objects(faults)
    objects = {n: i for i, n in enumerate(model.object_names)}
    truth = np.zeros((faults.n_trials, model.n_objects), dtype=bool)
    for t, objs in enumerate(names):
        truth[t, [objects[o] for o in objs if o in objects]] = True

    def sample(keys: jax.Array, index: np.ndarray) -> Trials:
        sim = simulate_keys(params, keys, _slice(faults, index), dtype=dtype)
        return Trials(sim.readings[:, cols], truth[index])

    return sample
