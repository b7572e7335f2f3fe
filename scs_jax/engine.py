"""Propagation, checking and diagnosis: pure functions of a compiled model.

`propagate` and `check` handle one trial under one suspension mask (DESIGN.md,
"Semantics"); `diagnose` runs detection and every candidate suspension for a batch of
trials in one jitted call, vmapped over masks and trials.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .consistency import AbstractConsistencyTest, ChiSquare
from .model import CompiledModel
from .parity import node_wls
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


def _select(src, s_val, s_var, s_ok, mean, var, ok):
    """The message a node sends one relation: best sensor, else best other-component value.

    A chain of elementwise comparisons (the first of equal variances wins) rather than
    a stack and argmin: candidates are few, and this keeps the XLA graph small.
    """

    def best(cands):
        m, v, a = cands[0]
        for m2, v2, a2 in cands[1:]:
            take = a2 & (~a | (v2 < v))
            m, v, a = jnp.where(take, m2, m), jnp.where(take, v2, v), a | a2
        return m, v, a

    sensors = [(s_val[i], s_var[i], s_ok[i]) for i in src.sensors]
    others = [(mean[j], var[j], ok[j]) for j in src.relations]
    if not sensors and not others:
        return jnp.zeros_like(s_var, shape=()), jnp.ones_like(s_var, shape=()), jnp.array(False)
    if not others:
        return best(sensors)
    if not sensors:
        return best(others)
    # Sensor preference: propagation stops at a node with a usable reading.
    ms, vs, a_s = best(sensors)
    mr, vr, a_r = best(others)
    return jnp.where(a_s, ms, mr), jnp.where(a_s, vs, vr), a_s | a_r


def propagate(model: CompiledModel, readings: Array, suspended: Array) -> Values:
    """One pass of messages in schedule order.

    Args:
        readings: [n_sensors]; NaN = missing.
        suspended: [n_objects] bool (components, then sensors).
    """
    n_comp = len(model.components)
    comp_off, sens_off = suspended[:n_comp], suspended[n_comp:]
    s_var = model.sensor_sigma**2
    s_ok = jnp.isfinite(readings) & ~sens_off
    s_val = jnp.where(s_ok, readings, 0.0)
    rels = [c.relations() for c in model.components]
    mean, var, ok = {}, {}, {}
    for spec in model.relations:
        rel = rels[spec.component][spec.local]
        picked = [_select(src, s_val, s_var, s_ok, mean, var, ok) for src in spec.sources]
        x = jnp.stack([p[0] for p in picked])
        v = jnp.stack([p[1] for p in picked])
        avail = ~comp_off[spec.component] & jnp.all(jnp.stack([p[2] for p in picked]))

        def f(x, fn=rel.fn):
            return fn(*x)

        jac = jax.jacfwd(f)(x)
        q = rel.q(*x) if callable(rel.q) else rel.q
        # Eq. 3.1: Σ_out = A Σ_in Aᵀ + Q with independent sources (a diagonal Σ_in).
        mean[spec.id] = jnp.where(avail, f(x), 0.0)
        var[spec.id] = jnp.where(avail, jnp.sum(jac**2 * v) + q, 1.0)
        ok[spec.id] = avail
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


def check(model: CompiledModel, values: Values, test: AbstractConsistencyTest, table: Array):
    """Test every node with ≥ 2 values (NodeStats, [n_nodes] each)."""
    idx = _slot_table(model)
    pad = lambda a, fill: jnp.concatenate([a, jnp.full((1,), fill, a.dtype)])  # noqa: E731
    z = pad(values.mean, 0)[idx]
    s2 = pad(values.variance, 1)[idx]
    ok = pad(values.valid, False)[idx]
    stat, dof = jax.vmap(test.statistic)(z, s2, ok)
    thr = table[jnp.clip(dof - 1, 0, table.shape[0] - 1), jnp.arange(model.n_nodes)]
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


def _cast(tree, dtype):
    def leaf(x):
        if isinstance(x, float) or (hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating)):
            return jnp.asarray(x, dtype)
        return x

    return jax.tree.map(leaf, tree)


def _with_params(model: CompiledModel, params: Mapping[str, Mapping[str, Array]]):
    comps = list(model.components)
    for name, fields in params.items():
        i = model.component_names.index(name)
        keys = tuple(fields)
        comps[i] = eqx.tree_at(
            lambda c, keys=keys: tuple(getattr(c, k) for k in keys),
            comps[i],
            tuple(fields[k] for k in keys),
        )
    return eqx.tree_at(lambda m: m.components, model, tuple(comps))


def _run(model, z, params, suspended, test, table) -> NodeStats:
    m = _with_params(model, params)
    return check(m, propagate(m, z, suspended), test, table)


_thresholds = eqx.filter_jit(threshold_table)  # shared by every kernel and batch shape


@eqx.filter_jit
def _detect(model, readings, params, test, table) -> NodeStats:
    """NodeStats [batch, n_nodes] with nothing suspended."""
    model, params = _cast(model, readings.dtype), _cast(params, readings.dtype)
    none = jnp.zeros((model.n_objects,), bool)
    return jax.vmap(lambda z, p: _run(model, z, p, none, test, table))(readings, params)


@eqx.filter_jit
def _isolate(model, readings, params, masks, test, table, chunk=None) -> Array:
    """[batch, n_masks] bool: every node consistent under that mask.

    `chunk` trials at a time (lax.map) keeps the [chunk, n_masks] intermediates in cache.
    """
    model, params = _cast(model, readings.dtype), _cast(params, readings.dtype)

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
    return _detect(model, readings, p, test, _thresholds(model, test, readings.dtype))


def _check_inputs(model, readings, pfa, test):
    readings = jnp.asarray(readings)
    if not jnp.issubdtype(readings.dtype, jnp.floating):
        readings = readings.astype(float)
    if readings.ndim != 2 or readings.shape[1] != model.n_sensors:
        raise ValueError(
            f"readings must have shape [batch, n_sensors={model.n_sensors}] "
            f"(sensors {list(model.sensor_names)[:4]}…); got {readings.shape}."
        )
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
    chunk: int | None = 256,
) -> Diagnosis:
    """Detect and isolate faults for a batch of trials (thesis Fig. 8), all at once.

    Args:
        model: a built model (`Model.build()`).
        readings: [batch, n_sensors] in `model.sensor_names` order; NaN = missing.
            Their dtype (float32 or float64) sets the computation's.
        pfa: SCS's P(FA) per node: a scalar, [n_nodes], or {node name: pfa} (others
            default to 0.01). Ignored if `test` is given.
        test: a consistency test (`ChiSquare`, `FixedThreshold`, `Percent`).
        candidates: "singles", "pairs", or a list of names / tuples of names.
        params: per-trial component fields, {component: {field: [batch, ...]}}.
        compact: isolate only the detected trials (gathered; identical results). False
            runs detection and isolation of every trial, two jitted calls, no host sync
            between them.
        chunk: trials per step of the isolation loop (None: all at once).

    Detection compiles once per model and batch shape; isolation once per candidate
    count and power-of-two bucket of detected trials.
    """
    readings, test = _check_inputs(model, readings, pfa, test)
    names, masks = candidate_masks(model, candidates)
    p = _validate_params(model, params, readings.shape[0])
    table = _thresholds(model, test, readings.dtype)
    nodes = _detect(model, readings, p, test, table)
    detected = jnp.any(nodes.reject, axis=-1)
    masks = jnp.asarray(masks)
    if not compact:
        suspects = detected[:, None] & _isolate(model, readings, p, masks, test, table, chunk)
    else:
        suspects = _isolate_detected(model, readings, p, masks, test, table, chunk, detected)
    return Diagnosis(detected, suspects, jnp.any(suspects, axis=-1), nodes, names,
                     model.node_names)


def _isolate_detected(model, readings, params, masks, test, table, chunk, detected) -> Array:
    """Isolation of the detected trials only, gathered into a power-of-two batch.

    Buckets bound recompiles to log2(batch) shapes; padding repeats a detected trial
    and is dropped. Identical to isolating every trial: an undetected trial has no
    suspects.
    """
    idx = np.flatnonzero(np.asarray(detected))
    out = np.zeros((readings.shape[0], masks.shape[0]), dtype=bool)
    if idx.size:
        size = min(1 << int(np.ceil(np.log2(idx.size))), readings.shape[0])
        take = jnp.asarray(np.concatenate([idx, np.full(size - idx.size, idx[0])]))
        sub = jax.tree.map(lambda a: a[take], (readings, params))
        out[idx] = np.asarray(_isolate(model, *sub, masks, test, table, chunk))[: idx.size]
    return jnp.asarray(out)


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
