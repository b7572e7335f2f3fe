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


def _messages(model, specs, s_val, s_var, s_ok, comp_off, mean, var, ok) -> None:
    """Relation messages of `specs` (schedule order) into the dicts mean/var/ok by id."""
    rels = [c.relations() for c in model.components]
    for spec in specs:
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


def _reject(z, s2, ok, test, table, nodes) -> Array:
    """[n] verdicts of the nodes `nodes` from their [n, width] values (no estimates)."""
    stat, dof = jax.vmap(test.statistic)(z, s2, ok)
    return (dof >= 1) & (stat > table[jnp.clip(dof - 1, 0, table.shape[0] - 1), nodes])


def _check_values(z, s2, ok, test, table, nodes) -> NodeStats:
    """Node tests from [n, width] values, variances and validity of the nodes `nodes`."""
    stat, dof = jax.vmap(test.statistic)(z, s2, ok)
    thr = table[jnp.clip(dof - 1, 0, table.shape[0] - 1), nodes]
    fit = jax.vmap(node_wls)(z, s2, ok)
    return NodeStats((dof >= 1) & (stat > thr), stat, dof, thr, fit.estimate, fit.variance)


class Plan(NamedTuple):
    """What one candidate's suspension can change (static): everything else keeps its
    unsuspended value bit for bit, so only these are recomputed."""

    suspended: tuple[int, ...]  # object ids
    relations: tuple[int, ...]  # positions in model.relations (schedule order)
    nodes: tuple[int, ...]  # nodes whose value set can change


def plan(model: CompiledModel, mask: np.ndarray) -> Plan:
    """The relations and nodes a suspension mask can affect (build-time closure)."""
    n_comp = len(model.component_names)
    off = set(np.flatnonzero(mask).tolist())
    off_sensors = {i - n_comp for i in off if i >= n_comp}
    changed: set[int] = set()
    order = []
    for pos, spec in enumerate(model.relations):
        hit = spec.component in off or any(
            any(s in off_sensors for s in src.sensors) or any(j in changed for j in src.relations)
            for src in spec.sources
        )
        if hit:
            changed.add(spec.id)
            order.append(pos)
    nodes = {model.sensor_node[s] for s in off_sensors}
    nodes |= {model.relations[p].target for p in order}
    return Plan(tuple(sorted(off)), tuple(order), tuple(sorted(nodes)))


def _consistent_under(model, z, base: Values, nominal: Array, pl: Plan, test, table) -> Array:
    """Every node consistent under one suspension, recomputing only what it changes:
    nodes it cannot change keep their unsuspended verdict (`nominal`)."""
    n_comp, s = len(model.components), model.n_sensors
    mask = np.zeros(model.n_objects, dtype=bool)
    mask[list(pl.suspended)] = True
    s_val, s_var, s_ok = _sensors(model, z, mask[n_comp:])
    lazy = lambda arr: _Lazy(lambda k: arr[s + k])  # noqa: E731
    mean, var, ok = lazy(base.mean), lazy(base.variance), lazy(base.valid)
    specs = [model.relations[p] for p in pl.relations]
    _messages(model, specs, s_val, s_var, s_ok, mask[:n_comp], mean, var, ok)
    untouched = np.ones(model.n_nodes, dtype=bool)
    untouched[list(pl.nodes)] = False
    fine = ~jnp.any(nominal & untouched)
    if not pl.nodes:
        return fine
    # The changed values written over the unsuspended ones, then the changed nodes'
    # rows gathered as `check` does.
    off = np.asarray([i - n_comp for i in pl.suspended if i >= n_comp], dtype=np.int32)
    ids = np.asarray([s + spec.id for spec in specs], dtype=np.int32)
    valid = base.valid.at[off].set(False) if off.size else base.valid
    vals = Values(base.mean, base.variance, valid)
    if ids.size:
        vals = Values(
            vals.mean.at[ids].set(jnp.stack([mean[spec.id] for spec in specs])),
            vals.variance.at[ids].set(jnp.stack([var[spec.id] for spec in specs])),
            vals.valid.at[ids].set(jnp.stack([ok[spec.id] for spec in specs])),
        )
    idx = _slot_table(model)[np.asarray(pl.nodes)]
    pad = lambda a, fill: jnp.concatenate([a, jnp.full((1,), fill, a.dtype)])  # noqa: E731
    zz, s2, vv = pad(vals.mean, 0)[idx], pad(vals.variance, 1)[idx], pad(vals.valid, False)[idx]
    nodes = np.asarray(pl.nodes, dtype=np.int32)
    return fine & ~jnp.any(_reject(zz, s2, vv, test, table, nodes))


class _Lazy(dict):
    """A dict that fetches missing entries (unchanged messages) from a function."""

    def __init__(self, fetch):
        super().__init__()
        self.fetch = fetch

    def __missing__(self, k):
        self[k] = v = self.fetch(k)
        return v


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


@eqx.filter_jit
def _isolate_planned(model, readings, params, plans, test, table) -> Array:
    """[batch, n_candidates]: as `_isolate`, but each candidate recomputes only the
    relations and nodes its suspension can change (`plans`, static), from the
    unsuspended values. Exact: unchanged messages are the same computation."""
    model, params = _cast(model, readings.dtype), _cast(params, readings.dtype)
    none = jnp.zeros((model.n_objects,), bool)

    def trial(zp):
        z, p = zp
        m = _with_params(model, p)
        base = propagate(m, z, none)
        nominal = check(m, base, test, table).reject
        return jnp.stack([_consistent_under(m, z, base, nominal, pl, test, table) for pl in plans])

    return jax.vmap(lambda z, p: trial((z, p)))(readings, params)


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
    chunk: int = 256,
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
        chunk: trials per isolation call (fixed, so isolation compiles once).
        method: "planned" recomputes, per candidate, only the relations and nodes its
            suspension can change (exact; fastest to run, slower to compile); "vmap"
            evaluates the whole model under every mask with `vmap`; "auto" plans when
            at least 4096 trials are isolated in the call and there are at most 128
            candidates. Both give identical results.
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
    if chunk < 1:
        raise ValueError(f"chunk must be a positive number of trials; got {chunk!r}.")
    which = np.flatnonzero(np.asarray(detected)) if compact else np.arange(readings.shape[0])
    # The planned kernel runs ~20x faster but takes longer to compile: worth it for
    # big batches, and for candidate sets small enough to unroll.
    planned = method == "planned" or (
        method == "auto" and len(names) <= _PLANNED_MAX and which.size >= _PLANNED_MIN_TRIALS
    )
    consistent = np.zeros((readings.shape[0], len(names)), dtype=bool)
    if planned:
        plans = _plans(model, masks)

        def kernel(r, q):
            return _isolate_planned(model, r, q, plans, test, table)
    else:
        masks = jnp.asarray(masks)

        def kernel(r, q):
            return _isolate(model, r, q, masks, test, table, chunk)

    # Fixed blocks of `chunk` trials (the last one padded by repetition) so that
    # isolation compiles once per model and candidate set, whatever the detections.
    for start in range(0, which.size, chunk):
        block = which[start : start + chunk]
        take = np.concatenate([block, np.full(chunk - block.size, block[-1])])
        sub = place(jax.tree.map(lambda a, take=take: a[take], (readings, p)))
        consistent[block] = np.asarray(kernel(*sub))[: block.size]
    suspects = jnp.asarray(consistent) & detected[:, None]
    return Diagnosis(detected, suspects, jnp.any(suspects, axis=-1), nodes, names, model.node_names)


_PLANNED_MAX = 128  # above this many candidates (pairs), one vmapped kernel compiles faster
_PLANNED_MIN_TRIALS = 4096  # below this many trials to isolate, compile time dominates

_PLAN_CACHE: dict = {}


def _plans(model: CompiledModel, masks: np.ndarray) -> tuple[Plan, ...]:
    key = (id(model), model.relations, masks.tobytes(), masks.shape)
    if key not in _PLAN_CACHE:
        _PLAN_CACHE[key] = tuple(plan(model, m) for m in masks)
    return _PLAN_CACHE[key]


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
