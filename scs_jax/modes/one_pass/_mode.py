"""The one-pass mode: the thesis's node-by-node propagation (DESIGN.md, "Semantics").

`propagate` and `check` handle one trial under one suspension mask (the semantics the
kernels reproduce, and the "vmap" method). By default detection and isolation run the
family kernels (`_kernels`) on index tables (`_program`): relations of one
kind as one call per level, each planned candidate recomputing only what its
suspension changes (`_planned.plan`), in fixed blocks of trials so that one
compile serves every batch size. `method="unrolled"` is the earlier kernels
(`_lanes`, `_planned.isolate`), traced relation by relation.
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ... import runtime
from ...consistency import AbstractConsistencyTest
from ...model import CompiledModel, cast, with_fields
from ...parity import node_wls
from .._base import AbstractMode, Detection, NodeStats
from .._blocks import padded_size
from . import _lanes as lanes
from ._family_calls import (
    _family_detect,
    _family_detect_isolate,
    _family_isolate,
    _family_isolate_ahead,
    block_size,
)
from ._messages import relation_output, select
from ._planned import best_schedule, cached_schedule, composes
from ._planned import isolate as _isolate_planned

__all__ = ["OnePass", "Values", "check", "propagate"]


class Values(NamedTuple):
    """Every value in the model for one trial and mask, by value id [n_sensors + n_relations]:
    sensors first, then relation messages in declaration order."""

    mean: Array
    variance: Array
    valid: Array


def _messages(model, specs, s_val, s_var, s_ok, comp_off, mean, var, ok) -> None:
    """Relation messages of `specs` (schedule order) into the dicts mean/var/ok by id."""
    rels = [c.relations() for c in model.components]

    def sensor(i):
        return s_val[i], s_var[i], s_ok[i]

    def message(j):
        return mean[j], var[j], ok[j]

    for spec in specs:
        picked = [select(src, sensor, message, s_var.dtype) for src in spec.sources]
        x = jnp.stack([p[0] for p in picked])
        v = jnp.stack([p[1] for p in picked])
        avail = ~comp_off[spec.component] & jnp.all(jnp.stack([p[2] for p in picked]))
        m, q = relation_output(rels[spec.component][spec.local], x, v)
        mean[spec.id] = jnp.where(avail, m, 0.0)
        var[spec.id] = jnp.where(avail, q, 1.0)
        ok[spec.id] = avail


def _sensors(model, readings, sens_off):
    s_ok = jnp.isfinite(readings) & ~sens_off
    return jnp.where(s_ok, readings, 0.0), model.sensor_sigma**2, s_ok


def propagate(model: CompiledModel, readings: Array, suspended: Array) -> Values:
    """One pass of messages in schedule order.

    Args:
        readings: [n_sensors]; NaN = missing.
        suspended: [n_objects] bool (components, then sensors).
    """
    n_comp = len(model.components)
    s_val, s_var, s_ok = _sensors(model, readings, suspended[n_comp:])
    mean, var, ok = {}, {}, {}
    _messages(model, model.relations, s_val, s_var, s_ok, suspended[:n_comp], mean, var, ok)
    ids = range(len(model.relations))

    def after(first, values):  # a sensor-only model has no relation values
        return jnp.concatenate([first, jnp.stack(values)]) if values else first

    return Values(
        after(s_val, [mean[k] for k in ids]),
        after(s_var, [var[k] for k in ids]),
        after(s_ok, [ok[k] for k in ids]),
    )


def _slot_table(model: CompiledModel) -> np.ndarray:
    """[n_nodes, max_values] value ids, padded with an always-invalid id."""
    pad = model.n_sensors + len(model.relations)
    width = max(len(s) for s in model.slots)
    return np.array([list(s) + [pad] * (width - len(s)) for s in model.slots], dtype=np.int32)


def check(
    model: CompiledModel, values: Values, test: AbstractConsistencyTest, table: Array
) -> NodeStats:
    """Test every node with ≥ 2 values (NodeStats, [n_nodes] each)."""
    idx = _slot_table(model)
    pad = lambda a, fill: jnp.concatenate([a, jnp.full((1,), fill, a.dtype)])  # noqa: E731
    z, s2, ok = (
        pad(values.mean, 0)[idx],
        pad(values.variance, 1)[idx],
        pad(values.valid, False)[idx],
    )
    return _check_values(z, s2, ok, test, table, np.arange(model.n_nodes))


def _check_values(z, s2, ok, test, table, nodes) -> NodeStats:
    """Node tests from [n, width] values, variances and validity of the nodes `nodes`."""
    stat, dof = jax.vmap(test.statistic)(z, s2, ok)
    thr = table[jnp.clip(dof - 1, 0, table.shape[0] - 1), nodes]
    fit = jax.vmap(node_wls)(z, s2, ok)
    return NodeStats((dof >= 1) & (stat > thr), stat, dof, thr, fit.estimate, fit.variance)


def with_params(model: CompiledModel, params):
    """The model with per-trial component fields {component: {field: value}} applied."""
    comps = list(model.components)
    for name, fields in params.items():
        i = model.component_names.index(name)
        comps[i] = with_fields(comps[i], fields)
    return eqx.tree_at(lambda m: m.components, model, tuple(comps))


def _run(model, z, params, suspended, test, table) -> NodeStats:
    m = with_params(model, params)
    return check(m, propagate(m, z, suspended), test, table)


@eqx.filter_jit
def _detect(model, readings, params, test, table) -> NodeStats:
    """NodeStats [batch, n_nodes] with nothing suspended."""
    model, params = cast(model, readings.dtype), cast(params, readings.dtype)
    none = jnp.zeros((model.n_objects,), bool)
    return jax.vmap(lambda z, p: _run(model, z, p, none, test, table))(readings, params)


@eqx.filter_jit
def _isolate(model, readings, params, masks, test, table, chunk=None) -> Array:
    """[batch, n_masks] bool: every node consistent under that mask.

    `chunk` trials at a time (lax.map) keeps the [chunk, n_masks] intermediates in cache.
    """
    model, params = cast(model, readings.dtype), cast(params, readings.dtype)

    def trial(zp):
        z, p = zp
        reject = jax.vmap(lambda s: _run(model, z, p, s, test, table).reject)(masks)
        return ~jnp.any(reject, axis=-1)

    return jax.lax.map(trial, (readings, params), batch_size=chunk)


class OnePass(AbstractMode):
    """The thesis's one-pass node propagation (sensor preference, no value back into its
    source, lowest variance, one test per node). The default mode.

    method: "planned" recomputes, per candidate, only the relations and nodes its
        suspension can change, and builds pairs of objects from their singles (exact);
        it runs as data (`_program`) through family kernels (`_kernels`:
        one vmapped call per kind of relation and level), so its compile time grows
        with the model's kinds and depth, not its size. "unrolled" is the same plan
        traced candidate by candidate (`_planned.isolate`, and `_lanes`
        detection): faster per trial on small models, but its compile time grows with
        the plan (spacecraft: ~20 s). "vmap" evaluates the whole model under every mask
        with `vmap`. "auto" (default) is "planned". All give the same diagnoses.
    """

    method: str = eqx.field(static=True, default="auto")
    name: ClassVar[str] = "one_pass"

    def __check_init__(self):
        if self.method not in ("auto", "planned", "unrolled", "vmap"):
            raise ValueError(
                f"method must be 'auto', 'planned', 'unrolled' or 'vmap'; got {self.method!r}."
            )

    def test_names(self, model):
        return model.node_names

    def max_dof(self, model):
        return model.max_dof

    def row_names(self, model):
        return None

    def validate(self, model, test):
        if model.loop is not None:
            raise ValueError(model.loop)

    def detect(self, model, readings, params, test, table, place) -> Detection:
        if self.method == "unrolled":
            nodes = _detect_unrolled(model, readings, params, test, table, place)
        else:
            size = block_size(model, readings.dtype, None)

            def kernel(r, q):
                return _family_detect(model, r, q, test, table)

            # The kernel returns [n_nodes, block]: transposing on the host is cheaper
            # than in XLA:CPU (a bool transpose there cost ~1 ms per 4096 trials).
            outs = _blockwise(kernel, readings, params, size, place, axis=1)
            nodes = NodeStats(*(jax.device_put(x.T) for x in outs))
        return Detection(nodes, nodes.estimate, None)

    def isolate(self, model, readings, params, masks, test, table, *, chunk, place, carry=None):
        n = readings.shape[0]
        if not n:
            return np.zeros((0, masks.shape[0]), bool)
        if self.method == "vmap":
            jmasks = jnp.asarray(masks)
            size = _CHUNK["vmap"] if chunk is None else int(chunk)

            def kernel(r, q):
                return _isolate(model, r, q, jmasks, test, table, size)

            return _blockwise(kernel, readings, params, size, place)
        consistent = np.zeros((n, masks.shape[0]), dtype=bool)
        for rows, sched in _parts(model, readings, masks):
            if self.method == "unrolled":
                size = _CHUNK["planned"] if chunk is None else int(chunk)

                def kernel(r, q, sched=sched):
                    return _isolate_planned(model, r, q, sched, test, table)
            else:
                size = block_size(model, readings.dtype, sched) if chunk is None else int(chunk)

                def kernel(r, q, sched=sched):
                    return _family_isolate(model, r, q, sched, test, table)

            consistent[rows] = _blockwise(kernel, *_take(rows, readings, params), size, place)
        return consistent

    def compile_isolation(self, model, readings, params, masks, test, table, *, chunk):
        if self.method not in ("auto", "planned") or not readings.shape[0]:
            return
        # The detected trials' parts are among all trials' parts (same schedules).
        for rows, sched in _parts(model, readings, masks):
            if not rows.size:
                continue
            size = block_size(model, readings.dtype, sched) if chunk is None else int(chunk)
            r, q = _block(*_take(rows[:size], readings, params), 0, size)
            _family_isolate_ahead(model, r, q, sched, test, table)

    def detect_and_isolate(
        self, model, readings, params, masks, test, table, *, chunk, place, every
    ):
        """Detection and isolation of every trial in one family kernel
        (`_kernels.detect_isolate`: one compile, the unsuspended run computed once), where
        isolating every trial is asked for (`every`) or costs little more than
        detecting it: no composed pairs. On the spacecraft (float32, blocks of 512) the
        one kernel costs 1.6 detections per trial with singles + groups, 6.5 with pairs
        (isolating alone: 1.5 and 6.2). None otherwise: the driver detects, then
        isolates the detected trials."""
        n = readings.shape[0]
        if self.method not in ("auto", "planned") or not n or (not every and composes(masks)):
            return None
        nodes = None
        consistent = np.zeros((n, masks.shape[0]), dtype=bool)
        for rows, sched in _parts(model, readings, masks):
            size = block_size(model, readings.dtype, sched, True) if chunk is None else int(chunk)

            def kernel(r, q, sched=sched):
                return _family_detect_isolate(model, r, q, sched, test, table)

            found, ok = _blockwise(kernel, *_take(rows, readings, params), size, place)
            if rows.size == n:
                nodes, consistent = found, ok
                break
            if nodes is None:
                nodes = [np.empty((n, *x.shape[1:]), x.dtype) for x in found]
            consistent[rows] = ok
            for dst, x in zip(nodes, found, strict=True):
                dst[rows] = x
        stats = NodeStats(*(jax.device_put(x) for x in nodes))
        return Detection(stats, stats.estimate, None), consistent


def _parts(model, readings, masks) -> list:
    """[(trial rows, planned schedule)]: trials whose readings are all finite may use the
    smaller closures of `_planned.plan(complete=True)`; the others need the general ones."""
    n = readings.shape[0]
    finite = np.all(np.isfinite(np.asarray(readings)), axis=1)
    if finite.all() and not composes(masks):
        # The complete-readings closures are never larger; the general schedule
        # (O(n²) on a sensed chain) is not needed.
        return [(np.arange(n), cached_schedule(model, masks, complete=True))]
    complete, general = best_schedule(model, masks)
    if complete is not general and finite.any():
        rows = np.arange(n)
        return [(rows[finite], complete), (rows[~finite], general)]
    return [(np.arange(n), general)]


def _take(rows, readings, params):
    """(readings, params) of the trials `rows` (all of them: unchanged)."""
    if rows.size == readings.shape[0]:
        return readings, params
    return jax.tree.map(lambda a: np.asarray(a)[rows], (readings, params))


def _block(readings, params, start: int, size: int):
    """Trials start … start + size - 1 of (readings, params), NumPy, the last ones
    repeated past the end of the batch."""
    n = readings.shape[0]
    if start + size <= n:  # a view, no copy
        part = slice(start, start + size)
    else:
        part = np.minimum(np.arange(start, start + size), n - 1)
    return jax.tree.map(lambda a: np.asarray(a)[part], (readings, params))


def _blockwise(kernel, readings, params, size: int, place, axis: int = 0):
    """kernel over fixed blocks of `size` trials (the last padded by repetition), so it
    compiles once whatever the batch size; its outputs (trials on `axis`) joined as
    NumPy arrays. Splitting, padding and joining happen on the host: on the device each
    new batch size would compile its own slices. On the CPU, blocks run on
    `runtime.threads()` threads."""
    n = readings.shape[0]
    readings, params = jax.tree.map(np.asarray, (readings, params))

    def block(start):
        return kernel(*place(_block(readings, params, start, size)))

    outs = runtime.in_threads(block, range(0, n, size))

    def join(*parts):
        return np.concatenate([np.asarray(x) for x in parts], axis=axis)[
            (slice(None),) * axis + (slice(n),)
        ]

    return jax.tree.map(join, *outs)


def _detect_unrolled(model, readings, params, test, table, place) -> NodeStats:
    n = readings.shape[0]
    take = np.minimum(np.arange(padded_size(n)), n - 1)
    sub = (
        jax.tree.map(lambda a: a[take], (readings, params))
        if take.size != n
        else (readings, params)
    )
    if take.size >= _LANES_MIN_TRIALS:
        nodes = NodeStats(*lanes.detect(model, *place(sub), test, table))
    else:
        nodes = _detect(model, *place(sub), test, table)
    return jax.tree.map(lambda a: a[:n], nodes) if take.size != n else nodes


_LANES_MIN_TRIALS = 1024  # from here the lane-layout detection's runtime beats its compile
_CHUNK = {"vmap": 256, "planned": 4096}
