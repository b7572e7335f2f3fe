"""Relation families: relations that compute the same function, evaluated as one call.

The eleven thrusters' force relations differ only in their parameters (f_nom, d, …),
so they are one *kind* of relation: one function of (array fields, source values),
evaluated for all of them with `vmap` over their stacked fields. A kernel built from
kinds grows with the number of kinds, not with the number of relations.

A kind is keyed by what it computes: the jaxpr of the relation's function and process
noise, traced with the component's array fields as inputs (its other constants, e.g. a
`Function`'s closed-over values, are in the jaxpr). Two models with the same kinds, e.g.
the same model built twice from fresh lambdas, give equal kinds, so jitted kernels
keyed on them compile once.

Grouping is a build step (Python, cached per model and dtype): relations are first
grouped by a cheap key (component class, static fields other than the name and node
names, field shapes, which relation), one member of each group is traced, and so is
its last member: if the two jaxprs differ (a relation whose function depends on its
component's name or node names), every member is traced.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from collections.abc import Mapping
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ._fields import with_fields

if TYPE_CHECKING:  # the built model calls `families` (its summary): no import back
    from ._compiled import CompiledModel

__all__ = ["Families", "Kind", "cheap_key", "families", "trial_index"]

_NAMING = ("name", "inputs", "outputs")


class Kind:
    """One relation function of (array fields, x_1 … x_n) → (value, q): relation `local`
    of a representative component with its array fields replaced.

    Equal (and hashed) by `key`, the digest of that function's jaxpr, so it can be a
    static jit argument: whichever member's component a kernel was traced with, it
    computes the same function.
    """

    def __init__(self, component, local: int, fields: tuple[str, ...], n_src: int, key: str):
        self.component, self.local = component, local
        self.fields, self.n_src, self.key = fields, n_src, key

    def __eq__(self, other):
        return isinstance(other, Kind) and other.key == self.key

    def __hash__(self):
        return hash(self.key)

    def __repr__(self):
        return f"Kind({self.n_src} sources, fields {self.fields})"

    def output(self, fields: Mapping[str, Array], x: Array, v: Array) -> tuple[Array, Array]:
        """(mean, variance) for one relation and trial; x, v: [n_src] (Eq. 3.1)."""
        rel = with_fields(self.component, fields).relations()[self.local]

        def f(x):
            y = rel.fn(*x)
            return y, y

        # The value as jacfwd's aux: the function is traced once, not twice.
        jac, y = jax.jacfwd(f, has_aux=True)(x)
        q = rel.q(*x) if callable(rel.q) else rel.q
        return y, jnp.sum(jac**2 * v) + q

    def value(self, fields: Mapping[str, Array], x: Array) -> tuple[Array, Array]:
        """(value, process noise q) for one relation and trial; x: [n_src] (the global
        mode's rows)."""
        rel = with_fields(self.component, fields).relations()[self.local]
        y = rel.fn(*x)
        q = rel.q(*x) if callable(rel.q) else rel.q
        return y, jnp.asarray(q, jnp.result_type(y))


class Families(NamedTuple):
    """Every relation's kind, and per kind its members' stacked array fields.

    kind_of[p], member_of[p]: relation p (schedule order) is member `member_of[p]` of
    kind `kinds[kind_of[p]]`. fields[k]: {field: [n_members, ...]} (numpy).
    members[k]: relation positions of kind k's members.
    """

    kinds: tuple[Kind, ...]
    kind_of: tuple[int, ...]
    member_of: tuple[int, ...]
    members: tuple[tuple[int, ...], ...]
    fields: tuple[dict[str, np.ndarray], ...]


def _array_field_names(comp) -> tuple[str, ...]:
    """Fields that are arrays (inputs of the kind; per-trial `params` may replace them)."""
    out = []
    for f in dataclasses.fields(comp):
        if f.metadata.get("static", False):
            continue
        v = getattr(comp, f.name)
        if isinstance(v, np.ndarray | jax.Array) and not isinstance(v, bool):
            out.append(f.name)
    return tuple(sorted(out))


def _value_key(v, depth: int = 0):
    """A hashable key of a static value: equal for equal values (functions by code and
    closure values), an identity key for anything else."""
    if depth > 4:
        return ("id", id(v))
    if v is None or isinstance(v, bool | int | float | complex | str | bytes | type):
        return v
    if isinstance(v, np.ndarray | jax.Array | np.generic):
        a = np.asarray(v)
        return ("array", a.shape, str(a.dtype), hashlib.sha1(a.tobytes()).hexdigest())
    if isinstance(v, tuple | list):
        return (type(v).__name__, tuple(_value_key(x, depth + 1) for x in v))
    if isinstance(v, functools.partial):
        return (
            "partial",
            _value_key(v.func, depth + 1),
            _value_key(v.args, depth + 1),
            _value_key(tuple(sorted(v.keywords.items())), depth + 1),
        )
    code = getattr(v, "__code__", None)
    if code is not None:
        cells = tuple(c.cell_contents for c in (v.__closure__ or ()))
        return (
            "function",
            code,
            _value_key(v.__defaults__, depth + 1),
            _value_key(cells, depth + 1),
        )
    return ("id", id(v))


def _cheap_key(comp, local: int, names: tuple[str, ...], n_src: int):
    static = tuple(
        (f.name, _value_key(getattr(comp, f.name)))
        for f in dataclasses.fields(comp)
        if f.name not in _NAMING and f.name not in names
    )
    shapes = tuple(
        (f, np.shape(getattr(comp, f)), str(np.asarray(getattr(comp, f)).dtype)) for f in names
    )
    return (type(comp), static, shapes, local, n_src)


def cheap_key(comp, local: int, n_src: int):
    """The build step's grouping key of relation `local` of `comp` (hashable)."""
    return _cheap_key(comp, local, _array_field_names(comp), n_src)


def _field_dtype(value, dtype):
    a = np.asarray(value)
    return dtype if np.issubdtype(a.dtype, np.floating) else a.dtype


def _trace(comp, local: int, names: tuple[str, ...], n_src: int, dtype) -> Kind:
    def g(fields, *x):
        rel = with_fields(comp, fields).relations()[local]
        value = rel.fn(*x)
        q = rel.q(*x) if callable(rel.q) else rel.q
        return jnp.asarray(value, dtype), jnp.asarray(q, dtype)

    fields = {
        f: jax.ShapeDtypeStruct(np.shape(getattr(comp, f)), _field_dtype(getattr(comp, f), dtype))
        for f in names
    }
    closed = jax.make_jaxpr(g)(fields, *[jax.ShapeDtypeStruct((), dtype)] * n_src)
    consts = tuple(_value_key(c) for c in closed.consts)
    key = hashlib.sha1(repr((str(closed.jaxpr), consts, names, n_src)).encode()).hexdigest()
    return Kind(comp, local, names, n_src, key)


_CACHE: dict = {}
_CACHE_MAX = 16


def families(model: CompiledModel, dtype) -> Families:
    """The model's relations grouped into kinds (cached per model object and dtype)."""
    dtype = jnp.dtype(dtype)
    key = (id(model), dtype)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is model:
        return hit[1]
    out = _families(model, dtype)
    if len(_CACHE) >= _CACHE_MAX:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = (model, out)
    return out


def _families(model: CompiledModel, dtype) -> Families:
    groups: dict = {}
    for p, spec in enumerate(model.relations):
        comp = model.components[spec.component]
        names = _array_field_names(comp)
        cheap = _cheap_key(comp, spec.local, names, len(spec.sources))
        groups.setdefault(cheap, (names, []))[1].append(p)

    by_key: dict[str, int] = {}
    kinds: list[Kind] = []
    members: list[list[int]] = []
    kind_of = [0] * len(model.relations)

    def add(kind: Kind, p: int):
        if kind.key not in by_key:
            by_key[kind.key] = len(kinds)
            kinds.append(kind)
            members.append([])
        k = by_key[kind.key]
        kind_of[p] = k
        members[k].append(p)

    def trace(p, names):
        spec = model.relations[p]
        comp = model.components[spec.component]
        return _trace(comp, spec.local, names, len(spec.sources), dtype)

    for names, ps in groups.values():
        first = trace(ps[0], names)
        if len(ps) > 1 and trace(ps[-1], names) != first:
            for p in ps:  # the function depends on more than the cheap key: trace each
                add(trace(p, names), p)
        else:
            for p in ps:
                add(first, p)
    member_of = [0] * len(model.relations)
    stacked = []
    for k, ps in enumerate(members):
        for i, p in enumerate(ps):
            member_of[p] = i
        comps = [model.components[model.relations[p].component] for p in ps]
        stacked.append(
            {
                f: np.stack(
                    [np.asarray(getattr(c, f), _field_dtype(getattr(c, f), dtype)) for c in comps]
                )
                for f in kinds[k].fields
            }
        )
    return Families(
        tuple(kinds),
        tuple(kind_of),
        tuple(member_of),
        tuple(tuple(m) for m in members),
        tuple(stacked),
    )


def trial_index(model, fams, params) -> tuple:
    """Where per-trial params go: ((kind, field, member slots, component), ...)."""
    out = []
    for comp, fields in params.items():
        ci = model.component_names.index(comp)
        for name in fields:
            placed = False
            for k, kind in enumerate(fams.kinds):
                if name not in kind.fields:
                    continue
                slots = tuple(
                    i for i, p in enumerate(fams.members[k]) if model.relations[p].component == ci
                )
                if slots:
                    out.append((k, name, slots, comp))
                    placed = True
            if not placed:
                raise ValueError(
                    f"params[{comp!r}][{name!r}]: per-trial fields must be array fields "
                    "(float or array values) of the component; this one is a Python int."
                )
    return tuple(out)
