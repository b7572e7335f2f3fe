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

__all__ = ["Diagnosis", "NodeStats", "Values", "check", "diagnose", "propagate"]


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
    """The message a node sends one relation: best sensor, else best other-component value."""
    cands_m = [s_val[i] for i in src.sensors] + [mean[j] for j in src.relations]
    cands_v = [s_var[i] for i in src.sensors] + [var[j] for j in src.relations]
    cands_ok = [s_ok[i] for i in src.sensors] + [ok[j] for j in src.relations]
    if not cands_m:
        return jnp.zeros_like(s_var, shape=()), jnp.ones_like(s_var, shape=()), jnp.array(False)
    m, v, a = jnp.stack(cands_m), jnp.stack(cands_v), jnp.stack(cands_ok)
    is_sensor = jnp.arange(len(cands_m)) < len(src.sensors)
    # Sensor preference: propagation stops at a node with a usable reading.
    eligible = jnp.where(jnp.any(a & is_sensor), a & is_sensor, a)
    best = jnp.argmin(jnp.where(eligible, v, jnp.inf))  # first of equal variances
    return m[best], v[best], jnp.any(eligible)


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


@eqx.filter_jit
def _diagnose(model, readings, params, masks, test):
    dtype = readings.dtype
    model, params, test = _cast(model, dtype), _cast(params, dtype), test
    table = threshold_table(model, test, dtype)
    none = jnp.zeros((model.n_objects,), bool)

    def trial(z, p):
        nominal = _run(model, z, p, none, test, table)
        under = jax.vmap(lambda s: _run(model, z, p, s, test, table).reject)(masks)
        return nominal, ~jnp.any(under, axis=-1)

    nominal, consistent = jax.vmap(trial)(readings, params)
    detected = jnp.any(nominal.reject, axis=-1)
    suspects = detected[:, None] & consistent
    return detected, suspects, jnp.any(suspects, axis=-1), nominal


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


def diagnose(
    model: CompiledModel,
    readings: Array,
    *,
    pfa: float | Sequence[float] | Mapping[str, float] | None = None,
    test: AbstractConsistencyTest | None = None,
    candidates: str | Sequence[str | Sequence[str]] = "singles",
    params: Mapping[str, Mapping[str, Any]] | None = None,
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

    Compiles once per model, batch shape and candidate count.
    """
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
    names, masks = candidate_masks(model, candidates)
    p = _validate_params(model, params, readings.shape[0])
    detected, suspects, isolated, nodes = _diagnose(model, readings, p, jnp.asarray(masks), test)
    return Diagnosis(detected, suspects, isolated, nodes, names, model.node_names)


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
