"""`flatten`: a hierarchy as one model, each subsystem component replaced by its inside."""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping

import equinox as eqx

from ..model import (
    AbstractComponent,
    CompiledModel,
    Group,
    Model,
    Relation,
    Sensor,
    groups_of,
    sensors_of,
)
from ._declare import CompiledHierarchy, Hierarchy
from ._tables import _SEP


class _Renamed(AbstractComponent):
    """A component seen under other node names (flatten's fallback for a component
    whose relations do not follow its `inputs`/`outputs` fields)."""

    name: str = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)
    inner: AbstractComponent
    nodes: tuple[tuple[str, str], ...] = eqx.field(static=True)

    def relations(self) -> tuple[Relation, ...]:
        m = dict(self.nodes)
        return tuple(
            Relation(tuple(m[s] for s in r.sources), m[r.target], r.fn, r.q)
            for r in self.inner.relations()
        )


def _rename(c: AbstractComponent, name: str, node: Mapping[str, str]) -> AbstractComponent:
    """`c` named `name` on nodes `node[...]`: a copy of its own class when renaming its
    `name`, `inputs`, `outputs` (and any field of Relations) renames its relations,
    else `_Renamed` (same relations; its fields are then not per-trial params)."""

    def moved(r: Relation) -> Relation:
        return r._replace(sources=tuple(node[s] for s in r.sources), target=node[r.target])

    want = [(moved(r).sources, moved(r).target) for r in c.relations()]
    new = copy.copy(c)
    try:
        object.__setattr__(new, "name", name)
        object.__setattr__(new, "inputs", tuple(node[p] for p in c.inputs))
        object.__setattr__(new, "outputs", tuple(node[p] for p in c.outputs))
        for f in dataclasses.fields(c):
            v = getattr(c, f.name)
            if isinstance(v, tuple) and v and all(isinstance(r, Relation) for r in v):
                object.__setattr__(new, f.name, tuple(moved(r) for r in v))
        if [(r.sources, r.target) for r in new.relations()] == want:
            return new
    except (AttributeError, TypeError, KeyError, dataclasses.FrozenInstanceError):
        pass
    return _Renamed(
        name,
        tuple(node[p] for p in c.inputs),
        tuple(node[p] for p in c.outputs),
        c,
        tuple(node.items()),
    )


def flatten(h: CompiledHierarchy | Hierarchy) -> CompiledModel:
    """The hierarchy as one model: each subsystem component replaced by its inside.

    Sub-model components become "sub/name", its internal nodes "sub/node", its ports the
    parent's nodes; its own sensors "sub/sensor" (a shared sensor is the parent's, once);
    its groups "sub/group"; a top group holding a subsystem holds all its components.
    `sensor_names` equal `h.sensor_names`, so the same readings feed both.
    """
    if isinstance(h, Hierarchy):
        h = h.build()
    if not isinstance(h, CompiledHierarchy):
        raise ValueError(f"flatten takes a Hierarchy; got {type(h).__name__}.")
    top = h.top
    inside = {}  # subsystem -> (its model, node map, object name map)
    for name, sub, ports, shared in zip(
        h.subsystem_names, h.levels[1:], h.ports, h.shared, strict=True
    ):
        nodes = {n: f"{name}{_SEP}{n}" for n in sub.node_names} | dict(ports)
        objects = {o: f"{name}{_SEP}{o}" for o in sub.object_names} | dict(shared)
        inside[name] = (sub, nodes, objects)
    comps = []
    for c in top.components:
        if c.name not in inside:
            comps.append(c)
            continue
        sub, nodes, objects = inside[c.name]
        comps += [_rename(sc, objects[sc.name], nodes) for sc in sub.components]
    sensors = sensors_of(top)
    for name, (sub, nodes, objects) in inside.items():
        shared = dict(h.shared[h.subsystem_names.index(name)])
        sensors += [
            Sensor(objects[s.name], nodes[s.node], s.sigma)
            for s in sensors_of(sub)
            if s.name not in shared
        ]
    parts = {
        o: [objects[c] for c in sub.component_names] for o, (sub, _, objects) in inside.items()
    }
    groups = groups_of(top, parts)
    for name, (sub, _, objects) in inside.items():
        renamed = {o: (n,) for o, n in objects.items()}
        groups += [Group(f"{name}{_SEP}{g.name}", g.members) for g in groups_of(sub, renamed)]
    return Model(comps, sensors, groups).build()
