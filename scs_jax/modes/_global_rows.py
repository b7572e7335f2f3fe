"""The global mode's system: its rows (constraints and readings), the initial guess,
the Jacobian, and which of them change between trials (jaxpr data flow)."""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.extend import core as jcore

from ..model import CompiledModel
from .one_pass import with_params


class System(NamedTuple):
    """The rows of a model's global system (static, built once per model)."""

    constraints: tuple[tuple[int, int, int, tuple[int, ...]], ...]  # (comp, local, target, srcs)
    sensor_rows: tuple[int, ...]  # node of each sensor row (sensor order)
    row_object: np.ndarray  # [n_rows] object id (components first, then sensors)
    row_names: tuple[str, ...]
    sensed: tuple[tuple[int, tuple[int, ...]], ...]  # initial guess: (node, sensors)
    filled: tuple[tuple[int, int, int, tuple[int, ...]], ...]  # (node, comp, local, srcs)

    @property
    def n_rows(self) -> int:
        return len(self.constraints) + len(self.sensor_rows)


def _system(model: CompiledModel) -> System:
    return _build_system(
        model.relations,
        model.sensor_node,
        model.node_names,
        model.component_names,
        model.sensor_names,
    )


class _Static(NamedTuple):  # the static fields a System is built from
    relations: tuple
    sensor_node: tuple[int, ...]
    node_names: tuple[str, ...]
    component_names: tuple[str, ...]
    sensor_names: tuple[str, ...]


@functools.lru_cache(maxsize=64)
def _build_system(*fields) -> System:
    model = _Static(*fields)
    nodes = model.node_names
    cons, names, obj = [], [], []
    fwd = set()
    for spec in sorted(model.relations, key=lambda s: s.id):
        if spec.forward:
            srcs = tuple(src.node for src in spec.sources)
            cons.append((spec.component, spec.local, spec.target, srcs))
            names.append(spec.label)
            obj.append(spec.component)
            fwd.add(spec.component)
    missing = [n for i, n in enumerate(model.component_names) if i not in fwd]
    if missing:
        raise ValueError(
            f"mode='global': components {missing} offer no forward relation (one whose "
            "target is among the component's outputs); the global mode takes a component's "
            "forward relations as its constraints. Declare the constraint with the output "
            "as its target."
        )
    n_comp = len(model.component_names)
    for i, (s, v) in enumerate(zip(model.sensor_names, model.sensor_node, strict=True)):
        names.append(f"{s} (reads {nodes[v]})")
        obj.append(n_comp + i)
    # Initial guess for Gauss–Newton: sensed nodes from their readings, then any relation
    # (forward or reverse) whose sources are known, breadth first.
    sensed = {}
    for i, v in enumerate(model.sensor_node):
        sensed.setdefault(v, []).append(i)
    known = set(sensed)
    filled = []
    grew = True
    while grew:
        grew = False
        for spec in sorted(model.relations, key=lambda s: s.id):
            srcs = tuple(src.node for src in spec.sources)
            if spec.target not in known and all(u in known for u in srcs):
                filled.append((spec.target, spec.component, spec.local, srcs))
                known.add(spec.target)
                grew = True
    return System(
        tuple(cons),
        tuple(model.sensor_node),
        np.asarray(obj, dtype=np.int64),
        tuple(names),
        tuple((v, tuple(s)) for v, s in sensed.items()),
        tuple(filled),
    )


def system(model: CompiledModel) -> System:
    """The rows of `model`'s global system (row names, the object of each row)."""
    return _system(model)


# --- rows, for one trial ---------------------------------------------------------


def _initial(model, sys: System, z: Array) -> Array:
    """Initial guess [N]: a sensed node's mean finite reading, then relations in
    breadth-first order; 0 where nothing reaches. Built as scalars and stacked once
    (a chain of scatters compiles slowly)."""
    rels = [c.relations() for c in model.components]
    ok = jnp.isfinite(z)
    zf = jnp.where(ok, z, 0.0)
    val = {}
    for v, sensors in sys.sensed:
        idx = np.asarray(sensors)
        n = jnp.sum(ok[idx]).astype(z.dtype)
        val[v] = jnp.where(n > 0, jnp.sum(zf[idx]) / jnp.maximum(n, 1.0), 0.0)
    for v, ci, li, srcs in sys.filled:
        f = rels[ci][li].fn(*(val[u] for u in srcs))
        val[v] = jnp.where(jnp.isfinite(f), f, 0.0)
    zero = jnp.zeros((), z.dtype)
    return jnp.stack([jnp.asarray(val.get(v, zero), z.dtype) for v in range(model.n_nodes)])


def _rows(model, sys: System, x: Array, z: Array):
    """Residuals r [M], variances s [M], magnitudes [M] (for rounding tolerances)."""
    rels = [c.relations() for c in model.components]
    r, s, mag = [], [], []
    for ci, li, t, srcs in sys.constraints:
        rel = rels[ci][li]
        xs = [x[u] for u in srcs]
        f = rel.fn(*xs)
        q = rel.q(*xs) if callable(rel.q) else rel.q
        r.append(x[t] - f)
        s.append(jnp.asarray(q, x.dtype))
        mag.append(jnp.abs(x[t]) + jnp.abs(f))
    if sys.sensor_rows:
        xn = x[jnp.asarray(sys.sensor_rows)]
        sig2 = model.sensor_sigma.astype(x.dtype) ** 2
        return (
            jnp.concatenate([jnp.stack(r), xn - z]) if r else xn - z,
            jnp.concatenate([jnp.stack(s), sig2]) if s else sig2,
            jnp.concatenate([jnp.stack(mag), jnp.abs(xn) + jnp.abs(z)])
            if mag
            else jnp.abs(xn) + jnp.abs(z),
        )
    return jnp.stack(r), jnp.stack(s), jnp.stack(mag)


def _jacobian(model, sys, x, z):
    return jax.jacfwd(lambda y: _rows(model, sys, y, z)[0])(x)


def _depends(fn, *args) -> bool:
    """Whether any output of fn depends on its inputs (jaxpr data flow; conservative)."""
    jaxpr = jax.make_jaxpr(fn)(*args).jaxpr
    dep = set(jaxpr.invars)
    for eqn in jaxpr.eqns:
        if any(isinstance(v, jcore.Var) and v in dep for v in eqn.invars):
            dep.update(v for v in eqn.outvars)
    return any(isinstance(v, jcore.Var) and v in dep for v in jaxpr.outvars)


_VARIES: dict = {}  # id(model) -> (model, {(fields, what): bool}); the model kept alive


def _varies(model, fields, what: str) -> bool:
    """Whether the Jacobian (what="jacobian") or the row variances ("variance") depend
    on x or on the per-trial parameter fields `fields` (jaxpr data flow; conservative)."""
    held, known = _VARIES.get(id(model), (None, {}))
    if held is not model:
        if len(_VARIES) > 32:
            _VARIES.clear()
        known = {}
        _VARIES[id(model)] = (model, known)
    if (fields, what) not in known:
        sys = _system(model)
        index = {n: i for i, n in enumerate(model.component_names)}
        leaves = {n: {f: getattr(model.components[index[n]], f) for f in fs} for n, fs in fields}
        x, z = jnp.zeros((model.n_nodes,)), jnp.zeros((model.n_sensors,))
        if what == "jacobian":
            fn = lambda x, p: _jacobian(with_params(model, p), sys, x, z)  # noqa: E731
        else:
            fn = lambda x, p: _rows(with_params(model, p), sys, x, z)[1]  # noqa: E731
        known[(fields, what)] = _depends(fn, x, leaves)
    return known[(fields, what)]
