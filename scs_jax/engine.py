"""Propagation, checking and diagnosis: pure functions of a compiled model.

`propagate` and `check` handle one trial under one suspension mask (DESIGN.md,
"Semantics"). `diagnose` detects (one jitted call over the batch), then isolates the
detected trials in fixed blocks, either vmapped over masks and trials here ("vmap"), or
with `scs_jax.planned`, which recomputes only what each suspension changes. Large
batches detect with the lane-layout kernel of `scs_jax.lanes` (same decisions).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from . import lanes
from .consistency import AbstractConsistencyTest, ChiSquare
from .messages import cast, relation_output, select, with_fields
from .model import CompiledModel
from .parity import node_wls
from .planned import best_schedule
from .planned import isolate as _isolate_planned
from .sharding import shard_trials
from .suspensions import candidate_masks

__all__ = ["Diagnosis", "NodeStats", "Values", "check", "detect", "diagnose", "propagate"]


class Values(NamedTuple):
    """Every value in the model for one trial and mask, by value id [n_sensors + n_relations]:
    sensors first, then relation messages in declaration order."""

    mean: Array
    variance: Array
    valid: Array


class NodeStats(NamedTuple):
    """Per-node results, [n_nodes] each (plus leading batch axes)."""

    reject: Array
    statistic: Array  # the test's statistic (SCS: D)
    dof: Array  # m − 1 over available values
    threshold: Array  # the threshold applied at that dof
    estimate: Array  # WLS estimate x̂
    variance: Array  # var(x̂)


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
    return Values(
        jnp.concatenate([s_val, jnp.stack([mean[k] for k in ids])]),
        jnp.concatenate([s_var, jnp.stack([var[k] for k in ids])]),
        jnp.concatenate([s_ok, jnp.stack([ok[k] for k in ids])]),
    )


def _slot_table(model: CompiledModel) -> np.ndarray:
    """[n_nodes, max_values] value ids, padded with an always-invalid id."""
    pad = model.n_sensors + len(model.relations)
    width = max(len(s) for s in model.slots)
    return np.array([list(s) + [pad] * (width - len(s)) for s in model.slots], dtype=np.int32)


def threshold_table(model: CompiledModel, test: AbstractConsistencyTest, dtype) -> Array:
    """[max(max_dof, 1), n_nodes]: the threshold at each node for dof = 1, 2, …"""
    dofs = jnp.arange(1, max(model.max_dof, 1) + 1)
    table = jax.vmap(test.threshold)(dofs)
    return jnp.broadcast_to(table.reshape(len(dofs), -1), (len(dofs), model.n_nodes)).astype(dtype)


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


class Diagnosis(eqx.Module):
    """Batched diagnosis. Arrays lead with the batch axis.

    detected [batch]: some node rejects with nothing suspended.
    suspects [batch, n_candidates]: detected, and every node is consistent under that
        candidate's suspension.
    isolated [batch]: at least one suspect ("isolation failed" = detected & ~isolated).
    nodes: NodeStats of the unsuspended run, [batch, n_nodes] each.
    """

    detected: Array
    suspects: Array
    isolated: Array
    nodes: NodeStats
    candidate_names: tuple[str, ...] = eqx.field(static=True)
    node_names: tuple[str, ...] = eqx.field(static=True)

    def suspect_names(self, trial: int) -> list[str]:
        """Names of the suspects of one trial."""
        row = np.asarray(self.suspects[trial])
        return [n for n, s in zip(self.candidate_names, row, strict=True) if s]


def _with_params(model: CompiledModel, params: Mapping[str, Mapping[str, Array]]):
    comps = list(model.components)
    for name, fields in params.items():
        i = model.component_names.index(name)
        comps[i] = with_fields(comps[i], fields)
    return eqx.tree_at(lambda m: m.components, model, tuple(comps))


def _run(model, z, params, suspended, test, table) -> NodeStats:
    m = _with_params(model, params)
    return check(m, propagate(m, z, suspended), test, table)


_thresholds = eqx.filter_jit(threshold_table)  # shared by every kernel and batch shape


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


def _validate_params(model: CompiledModel, params, batch: int) -> dict:
    params = {} if params is None else params
    out = {}
    for name, fields in params.items():
        if name not in model.component_names:
            raise ValueError(
                f"params names unknown component {name!r}; components are "
                f"{list(model.component_names)}."
            )
        i = model.component_names.index(name)
        out[name] = {}
        for f, v in fields.items():
            if f not in model.param_fields[i]:
                raise ValueError(
                    f"params[{name!r}] names {f!r}, which is not an array field of that "
                    f"component; per-trial fields are {list(model.param_fields[i])}."
                )
            v = jnp.asarray(v)
            ref = np.shape(getattr(model.components[i], f))
            if v.shape != (batch, *ref):
                raise ValueError(
                    f"params[{name!r}][{f!r}] must have shape {(batch, *ref)} "
                    f"(batch, then the field's shape); got {v.shape}."
                )
            out[name][f] = v
    return out


def detect(
    model: CompiledModel,
    readings: Array,
    *,
    pfa: float | Sequence[float] | Mapping[str, float] | None = None,
    test: AbstractConsistencyTest | None = None,
    params: Mapping[str, Mapping[str, Any]] | None = None,
) -> NodeStats:
    """Detection only: NodeStats [batch, n_nodes] of the unsuspended run (no isolation).

    The statistic and dof do not depend on pfa, so threshold tuning can compute them
    once per training set. Arguments as in `diagnose`.
    """
    readings, test = _check_inputs(model, readings, pfa, test)
    p = _validate_params(model, params, readings.shape[0])
    table = _thresholds(model, test, readings.dtype)
    return _detect_padded(model, readings, p, test, table, lambda t: t)


def _padded_size(n: int) -> int:
    """Batch sizes are rounded up (powers of two to 4096, then multiples of 4096) so
    that calls with nearby batch sizes share one compiled detection kernel."""
    return max(1, 1 << (n - 1).bit_length()) if n <= 4096 else -(-n // 4096) * 4096


def _detect_padded(model, readings, params, test, table, place) -> NodeStats:
    n = readings.shape[0]
    take = np.minimum(np.arange(_padded_size(n)), n - 1)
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


def _check_inputs(model, readings, pfa, test):
    readings = jnp.asarray(readings)
    if not jnp.issubdtype(readings.dtype, jnp.floating):
        readings = readings.astype(float)
    if readings.ndim != 2 or readings.shape[1] != model.n_sensors:
        raise ValueError(
            f"readings must have shape [batch, n_sensors={model.n_sensors}] "
            f"(sensors {list(model.sensor_names)[:4]}…); got {readings.shape}."
        )
    if readings.shape[0] == 0:
        raise ValueError("readings hold no trial: give at least one row.")
    if test is None:
        test = ChiSquare(_pfa_vector(model, 0.01 if pfa is None else pfa))
    elif pfa is not None:
        raise ValueError("Give either pfa (for the chi-square test) or test, not both.")
    if not isinstance(test, AbstractConsistencyTest):
        raise ValueError(f"test must be a consistency test object; got {test!r}.")
    return readings, test


def diagnose(
    model: CompiledModel,
    readings: Array,
    *,
    pfa: float | Sequence[float] | Mapping[str, float] | None = None,
    test: AbstractConsistencyTest | None = None,
    candidates: str | Sequence[str | Sequence[str]] = "singles",
    params: Mapping[str, Mapping[str, Any]] | None = None,
    compact: bool = True,
    chunk: int | None = None,
    method: str = "auto",
    devices: Sequence[jax.Device] | None = None,
) -> Diagnosis:
    """Detect and isolate faults for a batch of trials (thesis Fig. 8), all at once.

    Args:
        model: a built model (`Model.build()`).
        readings: [batch, n_sensors] in `model.sensor_names` order; NaN = missing.
            Their dtype (float32 or float64) sets the computation's.
        pfa: SCS's P(FA) per node: a scalar, [n_nodes], or {node name: pfa} (others
            default to 0.01). Give `pfa` or `test`, not both.
        test: a consistency test (`ChiSquare`, `FixedThreshold`, `Percent`).
        candidates: "singles", "pairs", or a list of names / tuples of names.
        params: per-trial component fields, {component: {field: [batch, ...]}}.
        compact: isolate only the detected trials (gathered; identical results, since
            an undetected trial has no suspects). False isolates every trial.
        chunk: trials per isolation call (fixed, so isolation compiles once); default
            256 for "vmap", 4096 for "planned".
        method: "planned" (`scs_jax.planned`) recomputes, per candidate, only the
            relations and nodes its suspension can change, and builds pairs of objects
            from their singles (exact; fastest to run, slower to compile); "vmap"
            evaluates the whole model under every mask with `vmap`; "auto" plans when
            at least 4096 trials are isolated in the call and the planned kernel is
            small enough to compile quickly (`Schedule.units` <= 2500). Both give the same
            diagnoses (tested against each other and `scs_jax.reference`).
        devices: shard trials across these devices (`scs_jax.sharding`); the batch
            and `chunk` must be divisible by their number. Results equal one device's.

    Detection compiles once per model and batch shape; isolation once per model,
    candidate set and method.
    """
    readings, test = _check_inputs(model, readings, pfa, test)
    names, masks = candidate_masks(model, candidates)
    p = _validate_params(model, params, readings.shape[0])
    table = _thresholds(model, test, readings.dtype)
    place = (lambda t: t) if devices is None else (lambda t: shard_trials(t, devices))
    nodes = _detect_padded(model, readings, p, test, table, place)
    detected = jnp.any(nodes.reject, axis=-1)
    if method not in ("auto", "planned", "vmap"):
        raise ValueError(f"method must be 'auto', 'planned' or 'vmap'; got {method!r}.")
    which = np.flatnonzero(np.asarray(detected)) if compact else np.arange(readings.shape[0])
    if chunk is not None and (not isinstance(chunk, int | np.integer) or chunk < 1):
        raise ValueError(f"chunk must be a positive number of trials; got {chunk!r}.")
    consistent = np.zeros((readings.shape[0], len(names)), dtype=bool)
    parts = [(which, None)]
    if method != "vmap":
        # Trials whose readings are all finite may use the planned kernel's smaller
        # closures (`planned.plan(complete=True)`); the others need the general ones.
        complete, general = best_schedule(model, masks)
        parts = [(which, general)]
        if complete is not general:
            finite = np.asarray(jnp.all(jnp.isfinite(readings), axis=1))[which]
            parts = [(which[finite], complete), (which[~finite], general)]
    for rows, sched in parts:
        # The planned kernel runs 100x faster or more, but takes longer to compile.
        planned = sched is not None and (
            method == "planned"
            or (rows.size >= _PLANNED_MIN_TRIALS and sched.units <= _PLANNED_MAX_UNITS)
        )
        size = _CHUNK["planned" if planned else "vmap"] if chunk is None else int(chunk)
        if planned:

            def kernel(r, q, sched=sched):
                return _isolate_planned(model, r, q, sched, test, table)
        else:
            jmasks = jnp.asarray(masks)

            def kernel(r, q, jmasks=jmasks, size=size):
                return _isolate(model, r, q, jmasks, test, table, size)

        # Fixed blocks of `size` trials (the last one padded by repetition) so that
        # isolation compiles once per model and candidate set, whatever the detections.
        for start in range(0, rows.size, size):
            block = rows[start : start + size]
            take = np.concatenate([block, np.full(size - block.size, block[-1])])
            sub = place(jax.tree.map(lambda a, take=take: a[take], (readings, p)))
            consistent[block] = np.asarray(kernel(*sub))[: block.size]
    suspects = jnp.asarray(consistent) & detected[:, None]
    return Diagnosis(detected, suspects, jnp.any(suspects, axis=-1), nodes, names, model.node_names)


_LANES_MIN_TRIALS = 1024  # from here the lane-layout detection's runtime beats its compile
_PLANNED_MIN_TRIALS = 4096  # trials to isolate in one call: below, compile time dominates
# Above this unrolled size (spacecraft: 408 for singles + groups, 2058 with pairs) the
# planned kernel's compile takes minutes and GBs; "vmap" compiles in seconds.
_PLANNED_MAX_UNITS = 2500
_CHUNK = {"vmap": 256, "planned": 4096}


def _pfa_vector(model: CompiledModel, pfa) -> np.ndarray:
    if isinstance(pfa, Mapping):
        out = np.full(model.n_nodes, 0.01)
        for node, p in pfa.items():
            out[model.node_index(node)] = p
        pfa = out
    arr = np.asarray(pfa, dtype=float)
    if arr.shape not in ((), (model.n_nodes,)):
        raise ValueError(
            f"pfa must be a scalar or one value per node ({model.n_nodes}); got shape {arr.shape}."
        )
    if not np.all((arr > 0) & (arr < 1)):
        raise ValueError(f"pfa must lie in (0, 1); got {pfa!r}.")
    return arr
