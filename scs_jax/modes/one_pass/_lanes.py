"""Kernels with trials on the last axis ("lanes"): detection and the planned isolation.

Every value of a batch is a [B] vector: a sensor's reading, or a relation's output
(mean, variance, available). Relations and node tests are vmapped over the batch, so
a kernel is elementwise work over B that XLA fuses into loops, with no per-trial
gathers or transposes (where `_mode`'s per-trial vmapped kernels spend their time).
The semantics are `_mode.propagate` / `_mode.check`, value for value.
"""

from __future__ import annotations

from collections.abc import Mapping, MutableMapping

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from ...consistency import AbstractConsistencyTest
from ...model import CompiledModel, cast, with_fields
from ...parity import node_wls
from ._messages import relation_output, select

__all__ = ["Lanes", "detect"]

Store = MutableMapping[int, tuple[Array, Array, Array]]  # relation id -> (mean, var, ok)


class Lanes:
    """One batch's sensor values, and the relation/node work on them.

    readings: [B, n_sensors]; params: {component: {field: [B, ...]}}; table:
    [max_dof, n_nodes] thresholds (`scs_jax.modes.threshold_table`).
    """

    def __init__(self, model: CompiledModel, params, readings: Array, test, table: Array):
        self.model, self.params, self.test, self.table = model, params, test, table
        self.dtype = readings.dtype
        self.shape = (readings.shape[0],)
        z = readings.T
        ok = jnp.isfinite(z)
        self.s_val = [jnp.where(ok[i], z[i], 0.0) for i in range(model.n_sensors)]
        self.s_ok = [ok[i] for i in range(model.n_sensors)]
        self.s_var = model.sensor_sigma**2
        self.n_comp = len(model.components)

    def _sensor(self, suspended):
        off = {i - self.n_comp for i in suspended if i >= self.n_comp}

        def get(i):
            ok = jnp.array(False) if i in off else self.s_ok[i]
            return self.s_val[i], self.s_var[i], ok

        return get

    def relations(self, positions, suspended: tuple[int, ...], store: Store) -> None:
        """Outputs of the relations at `positions` (schedule order) under `suspended`
        (object ids) into `store`; their sources are read from `store`."""
        sensor, shape = self._sensor(suspended), self.shape
        for pos in positions:
            spec = self.model.relations[pos]
            if spec.component in suspended:
                zero, one = jnp.zeros((), self.dtype), jnp.ones((), self.dtype)
                store[spec.id] = (zero, one, jnp.array(False))
                continue
            picked = [select(src, sensor, store.__getitem__, self.dtype) for src in spec.sources]
            x = jnp.stack([jnp.broadcast_to(p[0], shape) for p in picked])
            v = jnp.stack([jnp.broadcast_to(p[1], shape) for p in picked])
            avail = picked[0][2]
            for p in picked[1:]:
                avail = avail & p[2]
            comp = self.model.components[spec.component]
            fields = self.params.get(self.model.component_names[spec.component], {})

            def one(fields, x, v, comp=comp, local=spec.local):
                return relation_output(with_fields(comp, fields).relations()[local], x, v)

            mean, var = jax.vmap(one, in_axes=(0, 1, 1))(fields, x, v)
            store[spec.id] = (
                jnp.where(avail, mean, 0.0),
                jnp.where(avail, var, 1.0),
                jnp.broadcast_to(avail, shape),
            )

    def _values(self, node: int, suspended, store: Store):
        """[m, B] values, variances and validity at `node` (its slot order)."""
        s, sensor = self.model.n_sensors, self._sensor(suspended)
        vals = [sensor(k) if k < s else store[k - s] for k in self.model.slots[node]]
        return tuple(
            jnp.stack([jnp.broadcast_to(v[c], self.shape) for v in vals]) for c in range(3)
        )

    def _threshold(self, node: int, dof: Array) -> Array:
        thr = self.table[0, node]
        for d in range(2, len(self.model.slots[node])):
            thr = jnp.where(dof == d, self.table[d - 1, node], thr)
        return thr

    def reject(self, node: int, suspended, store: Store) -> Array:
        """[B] bool: `node` rejects under `suspended`."""
        if len(self.model.slots[node]) < 2:
            return jnp.zeros(self.shape, bool)
        z, s2, ok = self._values(node, suspended, store)
        stat, dof = jax.vmap(self.test.statistic, in_axes=1)(z, s2, ok)
        return (dof >= 1) & (stat > self._threshold(node, dof))

    def stats(self, node: int, store: Store):
        """Unsuspended NodeStats fields of `node`, [B] each."""
        shape = self.shape
        if not self.model.slots[node]:
            zero = jnp.zeros(shape, self.dtype)
            dof = jnp.zeros(shape, jnp.int32)
            thr = jnp.broadcast_to(self.table[0, node], shape)
            return (
                jnp.zeros(shape, bool),
                zero,
                dof,
                thr,
                zero,
                jnp.full(shape, jnp.inf, self.dtype),
            )
        z, s2, ok = self._values(node, (), store)
        stat, dof = jax.vmap(self.test.statistic, in_axes=1)(z, s2, ok)
        fit = jax.vmap(node_wls, in_axes=1)(z, s2, ok)
        thr = jnp.broadcast_to(self._threshold(node, dof), shape)
        return (dof >= 1) & (stat > thr), stat, dof, thr, fit.estimate, fit.variance


BLOCK = 4096  # trials per pass: larger batches run block by block (cache-sized lanes)


@eqx.filter_jit
def detect(
    model: CompiledModel,
    readings: Array,
    params: Mapping[str, Mapping[str, Array]],
    test: AbstractConsistencyTest,
    table: Array,
) -> tuple[Array, ...]:
    """NodeStats fields [B, n_nodes] with nothing suspended (`NodeStats` order).

    A batch that is a multiple of BLOCK > BLOCK runs BLOCK trials at a time (lax.map).
    """
    model, params = cast(model, readings.dtype), cast(params, readings.dtype)

    def run(rp):
        r, p = rp
        lanes = Lanes(model, p, r, test, table)
        store: dict = {}
        lanes.relations(range(len(model.relations)), (), store)
        per_node = [lanes.stats(v, store) for v in range(model.n_nodes)]
        return tuple(jnp.stack([s[f] for s in per_node], axis=1) for f in range(6))

    return blockwise(run, (readings, params))


def blockwise(fn, tree):
    """fn over the leading axis of `tree` in BLOCK-sized pieces when that divides it."""
    b = jax.tree.leaves(tree)[0].shape[0]
    if b <= BLOCK or b % BLOCK:
        return fn(tree)
    split = jax.tree.map(lambda a: a.reshape(b // BLOCK, BLOCK, *a.shape[1:]), tree)
    out = jax.lax.map(fn, split)
    return jax.tree.map(lambda a: a.reshape(b, *a.shape[2:]), out)
