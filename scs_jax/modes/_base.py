"""The mode interface: how a suspension is checked.

A mode turns a compiled model, a batch of readings and a consistency test into
per-test statistics (detection) and, for each candidate suspension, whether every test
is consistent (isolation). `scs_jax.diagnose` is the driver around it (validation,
compaction, the threshold table, the result object) and never knows which mode runs.

- `OnePass` (the default): the thesis's node-by-node propagation, one test per node.
- `GlobalParity`: the whole model as one weighted least-squares system, one test.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..consistency import AbstractConsistencyTest
from ..model import CompiledModel

__all__ = ["AbstractMode", "Detection", "NodeStats", "threshold_table"]

Params = Mapping[str, Mapping[str, Array]]
Place = Callable  # puts a pytree of [batch, ...] arrays on the devices (sharding)


class NodeStats(NamedTuple):
    """Per-test results, [n_tests] each (plus leading batch axes). In the one-pass mode
    the tests are the nodes; in the global mode there is one test, the whole model."""

    reject: Array
    statistic: Array  # the test's statistic (SCS: D)
    dof: Array  # degrees of freedom of the test (one-pass: m − 1 over available values)
    threshold: Array  # the threshold applied at that dof
    estimate: Array  # one-pass: the node's WLS estimate x̂; global: NaN (see Detection)
    variance: Array  # one-pass: var(x̂); global: NaN


class Detection(NamedTuple):
    """What a mode's detection returns for a batch.

    tests: NodeStats [batch, n_tests].
    estimate: [batch, n_nodes] estimate of every node value (NaN where unobservable).
    residual: [batch, n_rows] normalized residual of every row of the mode's system, or
        None where the mode has no rows (one-pass).
    carry: what the mode's isolation may reuse (an object with `take(rows)` giving the
        carry of those trials), or None.
    """

    tests: NodeStats
    estimate: Array
    residual: Array | None
    carry: Any = None


class AbstractMode(eqx.Module):
    """How suspensions are checked. Subclasses are small final Modules of options."""

    name: eqx.AbstractClassVar[str]

    @abc.abstractmethod
    def test_names(self, model: CompiledModel) -> tuple[str, ...]:
        """Names of the tests the mode runs (the columns of `Diagnosis.nodes`)."""

    @abc.abstractmethod
    def max_dof(self, model: CompiledModel) -> int:
        """Largest dof any test can have (the threshold table's height)."""

    @abc.abstractmethod
    def row_names(self, model: CompiledModel) -> tuple[str, ...] | None:
        """Names of the rows of `Detection.residual`, or None."""

    @abc.abstractmethod
    def validate(self, model: CompiledModel, test: AbstractConsistencyTest) -> None:
        """Raise ValueError, before any tracing, if the mode cannot run this model/test."""

    @abc.abstractmethod
    def detect(
        self,
        model: CompiledModel,
        readings: Array,
        params: Params,
        test: AbstractConsistencyTest,
        table: Array,
        place: Place,
    ) -> Detection:
        """Unsuspended run: readings [batch, n_sensors]."""

    @abc.abstractmethod
    def isolate(
        self,
        model: CompiledModel,
        readings: Array,
        params: Params,
        masks: np.ndarray,
        test: AbstractConsistencyTest,
        table: Array,
        *,
        chunk: int | None,
        place: Place,
        carry: Any = None,
    ) -> np.ndarray:
        """[batch, n_masks] bool: every test consistent under that suspension mask.
        `carry`: the detection's carry of these trials (`Detection.carry.take`)."""

    def detect_and_isolate(
        self,
        model: CompiledModel,
        readings: Array,
        params: Params,
        masks: np.ndarray,
        test: AbstractConsistencyTest,
        table: Array,
        *,
        chunk: int | None,
        place: Place,
        every: bool,
    ) -> tuple[Detection, np.ndarray] | None:
        """(Detection, [batch, n_masks] consistent) of every trial at once, where the
        mode has such a kernel and it pays (`every`: the caller isolates every trial
        anyway); None: the driver runs `detect`, then `isolate` on the detected trials.
        The default has none."""
        return None

    def compile_isolation(
        self,
        model: CompiledModel,
        readings: Array,
        params: Params,
        masks: np.ndarray,
        test: AbstractConsistencyTest,
        table: Array,
        *,
        chunk: int | None,
    ) -> None:
        """Compile, without running them, the kernels that `isolate` will call on some of
        these trials (the driver calls it on a thread of its own while `detect` runs,
        so that the two kernels compile side by side). The default compiles nothing."""


def threshold_table(
    model: CompiledModel, test: AbstractConsistencyTest, dtype, max_dof=None, n_tests=None
) -> Array:
    """[max(max_dof, 1), n_tests]: the threshold of each test for dof = 1, 2, …

    Defaults: the one-pass mode's (model.max_dof, one test per node)."""
    max_dof = model.max_dof if max_dof is None else max_dof
    n_tests = model.n_nodes if n_tests is None else n_tests
    dofs = jnp.arange(1, max(max_dof, 1) + 1)
    table = jax.vmap(test.threshold)(dofs)
    return jnp.broadcast_to(table.reshape(len(dofs), -1), (len(dofs), n_tests)).astype(dtype)
