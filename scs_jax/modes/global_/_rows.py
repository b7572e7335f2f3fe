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

from ...model import CompiledModel, families
from ...model import trial_index as _trial_index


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


# --- rows, for one trial, by relation families ------------------------------------


class Group(NamedTuple):
    """Relations of one kind evaluated as one vmapped call (static tables)."""

    kind: int
    members: tuple[int, ...]  # [n] member slots of the kind
    sources: tuple[tuple[int, ...], ...]  # [n][n_src] source nodes
    targets: tuple[int, ...]  # [n] target nodes


class Assembly(NamedTuple):
    """The global system's rows as family calls (`scs_jax.model.families`): the traced program
    grows with the kinds (and the initial guess's depth), not with the relations. Built
    once per model, dtype and per-trial fields; kinds and tables are static, fields
    arrays, so models of one structure share the compiled kernels."""

    kinds: tuple  # Kind per family
    fields: tuple  # per kind {field: [n_members, ...]} at the dtype
    constraints: tuple[Group, ...]  # the constraint rows, by kind
    order: tuple[int, ...]  # constraint row i's position among the groups' outputs
    levels: tuple[tuple[Group, ...], ...]  # the initial guess's relations, level by level
    index: tuple  # per-trial fields: ((kind, field, member slots, component), ...)
    n_nodes: int


def _groups(fams, pos, rels) -> tuple[Group, ...]:
    """rels: (component, local, target, sources) -> Groups by kind (first seen first)."""
    by_kind: dict[int, list] = {}
    for ci, li, t, srcs in rels:
        p = pos[(ci, li)]
        by_kind.setdefault(fams.kind_of[p], []).append((fams.member_of[p], tuple(srcs), t))
    return tuple(
        Group(
            k,
            tuple(m for m, _, _ in items),
            tuple(s for _, s, _ in items),
            tuple(t for *_, t in items),
        )
        for k, items in by_kind.items()
    )


def param_fields(params) -> tuple:
    """The per-trial params' fields as a hashable key: ((component, (field, ...)), ...)."""
    return tuple(sorted((k, tuple(sorted(v))) for k, v in params.items()))


_ASSEMBLY: dict = {}  # (id(model), dtype, fields) -> (model, Assembly); the model kept alive


def assembly(model: CompiledModel, dtype, fields: tuple = ()) -> Assembly:
    """The model's rows by families at `dtype`; `fields`: the per-trial params' fields
    (`param_fields`)."""
    dtype = jnp.dtype(dtype)
    key = (id(model), dtype, fields)
    hit = _ASSEMBLY.get(key)
    if hit is not None and hit[0] is model:
        return hit[1]
    sys = _system(model)
    fams = families(model, dtype)
    pos = {(r.component, r.local): p for p, r in enumerate(model.relations)}
    constraints = _groups(fams, pos, sys.constraints)
    # Constraint i (sys order) is the next unused slot of its kind's group.
    start, group_of = 0, {}
    for g in constraints:
        group_of[g.kind] = iter(range(start, start + len(g.targets)))
        start += len(g.targets)
    order = tuple(next(group_of[fams.kind_of[pos[(ci, li)]]]) for ci, li, _, _ in sys.constraints)
    # The initial guess: a filled node's level is one more than its sources' (sensed: 0).
    level = {v: 0 for v, _ in sys.sensed}
    by_level: dict[int, list] = {}
    for v, ci, li, srcs in sys.filled:
        level[v] = 1 + max((level[u] for u in srcs), default=0)
        by_level.setdefault(level[v], []).append((ci, li, v, srcs))
    levels = tuple(_groups(fams, pos, by_level[lv]) for lv in sorted(by_level))
    index = _trial_index(model, fams, dict(fields))
    out = Assembly(fams.kinds, fams.fields, constraints, order, levels, index, model.n_nodes)
    if len(_ASSEMBLY) >= 32:
        _ASSEMBLY.pop(next(iter(_ASSEMBLY)))
    _ASSEMBLY[key] = (model, out)
    return out


class Trial(NamedTuple):
    """One trial's system: the assembly, its fields with the trial's params applied, and
    the sensors' sigma [S]."""

    asm: Assembly
    fields: tuple
    sigma: Array


def trial(asm: Assembly, sigma: Array, params) -> Trial:
    """`Trial` for one trial's params {component: {field: value}} (inside the vmap over
    trials; the fields `asm` was built for)."""
    fields = [dict(f) for f in asm.fields]
    for k, name, slots, comp in asm.index:
        base = jnp.asarray(fields[k][name])
        value = jnp.asarray(params[comp][name], base.dtype)
        fields[k][name] = base.at[np.asarray(slots)].set(value[None])
    return Trial(asm, tuple(fields), sigma)


def _call(t: Trial, g: Group, x: Array) -> tuple[Array, Array]:
    """A group's values and process noise [n] at node values x [N]."""
    kind = t.asm.kinds[g.kind]
    members = np.asarray(g.members)
    f = {name: jnp.asarray(t.fields[g.kind][name])[members] for name in kind.fields}
    srcs = np.asarray(g.sources, np.int32).reshape(len(g.members), kind.n_src)
    return jax.vmap(kind.value)(f, x[srcs])


def _initial(t: Trial, sys: System, z: Array) -> Array:
    """Initial guess [N]: a sensed node's mean finite reading, then relations level by
    level (breadth first); 0 where nothing reaches."""
    ok = jnp.isfinite(z)
    zf = jnp.where(ok, z, 0.0)
    node = np.asarray(sys.sensor_rows, np.int32)
    total = jax.ops.segment_sum(zf, node, t.asm.n_nodes)
    count = jax.ops.segment_sum(ok.astype(z.dtype), node, t.asm.n_nodes)
    x = jnp.where(count > 0, total / jnp.maximum(count, 1.0), 0.0)
    for level in t.asm.levels:
        for g in level:
            f, _ = _call(t, g, x)
            x = x.at[np.asarray(g.targets)].set(jnp.where(jnp.isfinite(f), f, 0.0).astype(z.dtype))
    return x


def _rows(t: Trial, sys: System, x: Array, z: Array):
    """Residuals r [M], variances s [M], magnitudes [M] (for rounding tolerances)."""
    r, s, mag = [], [], []
    for g in t.asm.constraints:
        f, q = _call(t, g, x)
        xt = x[np.asarray(g.targets)]
        r.append(xt - f)
        s.append(jnp.broadcast_to(q, f.shape).astype(x.dtype))
        mag.append(jnp.abs(xt) + jnp.abs(f))
    parts = []
    if r:
        order = np.asarray(t.asm.order)
        parts.append(tuple(jnp.concatenate(a)[order] for a in (r, s, mag)))
    if sys.sensor_rows:
        xn = x[np.asarray(sys.sensor_rows)]
        sig2 = t.sigma.astype(x.dtype) ** 2
        parts.append((xn - z, sig2, jnp.abs(xn) + jnp.abs(z)))
    return tuple(jnp.concatenate([p[i] for p in parts]) for i in range(3))


def _jacobian(t: Trial, sys: System, x: Array, z: Array) -> Array:
    return jax.jacfwd(lambda y: _rows(t, sys, y, z)[0])(x)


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
        asm = assembly(model, x.dtype, fields)
        if what == "jacobian":
            fn = lambda x, p: _jacobian(trial(asm, model.sensor_sigma, p), sys, x, z)  # noqa: E731
        else:
            fn = lambda x, p: _rows(trial(asm, model.sensor_sigma, p), sys, x, z)[1]  # noqa: E731
        known[(fields, what)] = _depends(fn, x, leaves)
    return known[(fields, what)]
