"""Declaring a model (plain Python) and building it into static arrays and a schedule.

    model = Model(components=[...], sensors=[...], groups=[...])
    compiled = model.build()

`build` validates everything, with errors that name the object and say what to do,
and compiles the message schedule of DESIGN.md's semantics into a `CompiledModel`
(`_compiled`, re-exported here). Nothing here is traced.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ._compiled import (
    CompiledModel,
    Group,
    NodeNameWarning,
    RedundancyWarning,
    RelationSpec,
    Sensor,
    SharedReadingWarning,
    SourceSpec,
    _check_sigma,
    _group,
)
from ._components import AbstractComponent, Relation, explain_trace_error
from ._lint import _undetectable, _unsourced_nodes, shared_readings

__all__ = [
    "CompiledModel",
    "Group",
    "Model",
    "NodeNameWarning",
    "RedundancyWarning",
    "RelationSpec",
    "Sensor",
    "SharedReadingWarning",
]


def _label(comp: str, rel: Relation) -> str:
    return f"{comp}: {', '.join(rel.sources)} -> {rel.target}"


def _check_scalar_fn(label: str, fn, n: int, what: str) -> None:
    args = [jax.ShapeDtypeStruct((), jnp.result_type(float))] * n
    try:
        out = jax.eval_shape(fn, *args)
    except Exception as e:  # the user's function failed on scalar inputs
        raise ValueError(
            f"Relation {label!r}: its {what} failed on {n} scalar inputs: {explain_trace_error(e)}"
        ) from e
    if not hasattr(out, "shape") or out.shape != ():
        shape = getattr(out, "shape", type(out).__name__)
        raise ValueError(
            f"Relation {label!r}: its {what} must return one scalar; it returned {shape}. "
            "A relation writes one node: split vector outputs into one relation per node."
        )


class Model:
    """A constraint model as declared: components, sensors, groups, and its nodes.

    `nodes` may be given to fix their order and to catch typos (every port and sensor
    must then name a declared node); by default the nodes are those the components
    touch, in order of first appearance.
    """

    def __init__(
        self,
        components: Sequence[AbstractComponent],
        sensors: Sequence[Sensor] = (),
        groups: Sequence[Group] = (),
        nodes: Sequence[str] | None = None,
    ):
        self.components = tuple(components)
        self.sensors = tuple(Sensor(*s) for s in sensors)
        self.groups = tuple(_group(g) for g in groups)
        self.nodes = None if nodes is None else tuple(nodes)

    def build(self) -> CompiledModel:
        """Validate and compile; raises ValueError naming the offending object."""
        comps, sensors, groups = self.components, self.sensors, self.groups
        for c in comps:
            if not isinstance(c, AbstractComponent):
                raise ValueError(f"{c!r} is not a component: subclass AbstractComponent.")
        # Python-float parameters become arrays: jit treats non-array leaves as static,
        # so a new gain value would otherwise recompile every kernel.
        comps = tuple(jax.tree.map(_arrayify, c) for c in comps)
        names = [c.name for c in comps] + [s.name for s in sensors] + [g.name for g in groups]
        seen = set()
        for n in names:
            if not isinstance(n, str) or not n:
                raise ValueError(f"Object name {n!r}: names must be non-empty strings.")
            if n in seen:
                raise ValueError(
                    f"Duplicate name {n!r}: components, sensors and groups share one namespace "
                    "(suspects are reported by name); rename one."
                )
            seen.add(n)
        # A node no component uses is redundant hardware when two or more sensors read
        # it (the thesis's low-level case, Fig. 9): tested on its own, isolated among
        # its sensors. One sensor alone there is a typo or a dangling reading: refused.
        alone: dict[str, int] = {}
        for s in sensors:
            alone[s.node] = alone.get(s.node, 0) + 1
        if not comps and not sensors:
            raise ValueError("Model has no components and no sensors: add some.")

        touched: dict[str, None] = {}
        for c in comps:
            ports = c.inputs + c.outputs
            if len(set(ports)) != len(ports):
                raise ValueError(f"Component {c.name!r} uses a node twice among its ports {ports}.")
            touched.update((p, None) for p in ports)  # a dict: ordered, O(1) membership
        touched.update((n, None) for n, k in alone.items() if k >= 2 and n not in touched)
        if not touched:
            raise ValueError(
                "Model has no components and no node with two or more sensors: nothing "
                "can be checked; add components, or a second sensor at a node."
            )
        if self.nodes is None:
            node_names = tuple(touched)
        else:
            node_names = self.nodes
            if len(set(node_names)) != len(node_names):
                raise ValueError(f"Duplicate node names in {node_names}.")
            for c in comps:
                for p in c.inputs + c.outputs:
                    if p not in node_names:
                        raise ValueError(
                            f"Component {c.name!r} names unknown node {p!r}: declare it in "
                            "`nodes` or fix the name."
                        )
            for n in node_names:
                if n not in touched:
                    raise ValueError(
                        f"Node {n!r} is not connected to any component nor read by two "
                        "sensors: connect it or remove it."
                    )
        node_of = {n: i for i, n in enumerate(node_names)}

        for s in sensors:
            _check_sigma(s.name, s.sigma)
            if s.node not in node_of:
                raise ValueError(
                    f"Sensor {s.name!r} is attached to node {s.node!r}, which no component "
                    "uses: connect it, remove the sensor, or add a second sensor there (a "
                    "node of redundant sensors)."
                )
        obj_names = [c.name for c in comps] + [s.name for s in sensors]
        group_members = []
        for g in groups:
            if not g.members:
                raise ValueError(f"Group {g.name!r} is empty: list the objects it suspends.")
            for m in g.members:
                if m not in obj_names:
                    raise ValueError(
                        f"Group {g.name!r} names unknown object {m!r}: groups hold components "
                        "and sensors of the model."
                    )
            group_members.append(tuple(sorted({obj_names.index(m) for m in g.members})))

        # Relations, globally numbered in declaration order.
        rels = []  # (component index, local index, Relation)
        for ci, c in enumerate(comps):
            rs = c.relations()
            if not rs:
                raise ValueError(f"Component {c.name!r} offers no relations.")
            ports = set(c.inputs + c.outputs)
            for li, r in enumerate(rs):
                label = _label(c.name, r)
                if r.target not in ports or not set(r.sources) <= ports or r.target in r.sources:
                    raise ValueError(
                        f"Relation {label!r} must read and write the component's own nodes "
                        f"{sorted(ports)}, and not write a node it reads."
                    )
                rels.append((ci, li, r))
        # Trace each relation function once per kind (`scs_jax.model.families`: same class,
        # static fields and field shapes): its first and last member, not all of them
        # (tracing every relation of a 10,000-object model took most of its build).
        from ._families import cheap_key

        kinds: dict = {}
        for ci, li, r in rels:
            kinds.setdefault(cheap_key(comps[ci], li, len(r.sources)), []).append((ci, li, r))
        for members in kinds.values():
            for ci, _, r in {id(m): m for m in (members[0], members[-1])}.values():
                label = _label(comps[ci].name, r)
                _check_scalar_fn(label, r.fn, len(r.sources), "function")
                if callable(r.q):
                    _check_scalar_fn(label, r.q, len(r.sources), "process noise q")

        sensors_at = [[] for _ in node_names]
        for si, s in enumerate(sensors):
            sensors_at[node_of[s.node]].append(si)
        into = [[] for _ in node_names]
        for k, (_, _, r) in enumerate(rels):
            into[node_of[r.target]].append(k)

        # Message dependencies: relation k reads, at each source node, the relations of
        # other components that write it (the fallback when no sensor value is usable).
        sources, deps = [], []
        for ci, _, r in rels:
            specs = []
            for u in r.sources:
                ui = node_of[u]
                others = tuple(j for j in into[ui] if rels[j][0] != ci)
                specs.append(SourceSpec(ui, tuple(sensors_at[ui]), others))
            sources.append(tuple(specs))
            deps.append(sorted({j for sp in specs for j in sp.relations}))
        order, loop = _topological(deps, [_label(comps[ci].name, r) for ci, _, r in rels])

        specs = tuple(
            RelationSpec(
                k,
                rels[k][0],
                rels[k][1],
                _label(comps[rels[k][0]].name, rels[k][2]),
                node_of[rels[k][2].target],
                sources[k],
                rels[k][2].target in comps[rels[k][0]].outputs,
            )
            for k in order
        )
        # Value ids at a node: sensor s -> s; relation k -> n_sensors + k (declaration id).
        slots = tuple(
            tuple(sensors_at[v]) + tuple(len(sensors) + k for k in into[v])
            for v in range(len(node_names))
        )
        param_fields = tuple(tuple(f for f, leaf in _array_fields(c)) for c in comps)
        compiled = CompiledModel(
            components=comps,
            sensor_sigma=jnp.asarray([s.sigma for s in sensors], dtype=float),
            node_names=node_names,
            sensor_names=tuple(s.name for s in sensors),
            component_names=tuple(c.name for c in comps),
            group_names=tuple(g.name for g in groups),
            group_members=tuple(group_members),
            sensor_node=tuple(node_of[s.node] for s in sensors),
            relations=specs,
            slots=slots,
            param_fields=param_fields,
            loop=loop,
            undetectable=_undetectable(specs, node_names, sensors_at, into, loop),
        )
        if self.nodes is None:
            for message in _unsourced_nodes(comps, node_names, sensors_at):
                warnings.warn(message, NodeNameWarning, stacklevel=2)
        for shared in shared_readings(compiled):
            if shared.certain:
                warnings.warn(shared.message(), SharedReadingWarning, stacklevel=2)
        return compiled


def _arrayify(x):
    return np.asarray(x, dtype=float) if isinstance(x, float) else x


def _array_fields(c: AbstractComponent):
    import dataclasses

    for f in dataclasses.fields(c):
        if f.metadata.get("static", False):
            continue
        v = getattr(c, f.name)
        if isinstance(v, float | int | np.ndarray | jax.Array) and not isinstance(v, bool):
            yield f.name, v


def _topological(deps: list[list[int]], labels: list[str]) -> tuple[list[int], str | None]:
    """Kahn's order (lowest id first), and None; with a cycle, declaration order and a
    message naming the loop (one-pass propagation refuses the model with it)."""
    n = len(deps)
    users = [[] for _ in range(n)]
    indeg = [len(d) for d in deps]
    for k, d in enumerate(deps):
        for j in d:
            users[j].append(k)
    ready = sorted(k for k in range(n) if indeg[k] == 0)
    order = []
    while ready:
        k = ready.pop(0)
        order.append(k)
        for u in users[k]:
            indeg[u] -= 1
            if indeg[u] == 0:
                ready.append(u)
        ready.sort()
    if len(order) == n:
        return order, None
    # Walk back along unresolved dependencies until a relation repeats: that is a loop.
    left = {k for k in range(n) if indeg[k] > 0}
    k, path = min(left), []
    while k not in path:
        path.append(k)
        k = next(j for j in deps[k] if j in left)
    cycle = path[path.index(k) :][::-1]  # dependencies reversed: the order values flow
    loop = cycle + cycle[:1]
    message = (
        "Propagation loop: " + " => ".join(repr(labels[j]) for j in loop) + ". Values would "
        "circulate through distinct components, so one-pass propagation (mode='one_pass') "
        "cannot order them: diagnose this model with mode='global' (the whole model as one "
        "least-squares system; loops need no cutting), or break the loop (e.g. drop a reverse "
        "relation or split the node) as the thesis does for GNC loops."
    )
    return list(range(n)), message
