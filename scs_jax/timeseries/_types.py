"""What flows between the steps of a series and what comes out of it: `Step` (what
`Carry.update` sees of a step), `Carry` (the state carried), `SeriesDiagnosis`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import numpy as np
from jax import Array

from ..modes import NodeStats


class Step(NamedTuple):
    """What `Carry.update` sees of step t, for a block of B trajectories.

    estimate, variance: [B, n_nodes] each node's WLS estimate x̂ and var(x̂) of the
        unsuspended run (one-pass; the global mode: the model's WLS, variance NaN).
    reject: [B, n_tests] the step's test verdicts.
    readings: [B, n_sensors] (NaN = missing). inputs: [B, n_inputs] or None.
    t: the step's index (int32 scalar).
    """

    estimate: Array
    variance: Array
    reject: Array
    readings: Array
    inputs: Array | None
    t: Array


class Carry(eqx.Module):
    """State carried between steps.

    init: pytree of arrays, [B, ...] (one per trajectory) or [...] (shared).
    params: state -> {component: {field: [B, ...]}}, the step's per-trial fields.
    update: (state, Step) -> next state, same structure, shapes and dtypes.
    """

    init: Any
    params: Callable = eqx.field(static=True)
    update: Callable = eqx.field(static=True)


class SeriesDiagnosis(eqx.Module):
    """Diagnosis of B trajectories of T steps (NumPy arrays, batch then time).

    detected [B, T]: some test rejects at that step (nothing suspended).
    reject [B, T, n_tests]: the tests' verdicts.
    suspects [B, T, n_candidates]: detected, and every test consistent under that
        candidate at that step.
    state: the carried state at the start of each step, [B, T, ...] per leaf (None
        without a carry); final_state: after the last step, [B, ...].
    nodes: NodeStats [B, T, n_tests] per step (`keep="all"`), else None.
    """

    detected: np.ndarray
    reject: np.ndarray
    suspects: np.ndarray
    state: Any
    final_state: Any
    nodes: NodeStats | None
    candidate_names: tuple[str, ...] = eqx.field(static=True)
    node_names: tuple[str, ...] = eqx.field(static=True)
    mode: str = eqx.field(static=True, default="one_pass")

    @property
    def isolated(self) -> np.ndarray:
        """[B, T]: at least one suspect at that step."""
        return self.suspects.any(axis=-1)

    def window(self, detection=None, isolation=None):
        """Persistence over the steps: `scs_jax.persistence.windowed` with these rules
        ("3-of-5", "3-consecutive", a rule object; default per step)."""
        from ..persistence import windowed

        return windowed(self.detected, self.suspects, detection, isolation)
