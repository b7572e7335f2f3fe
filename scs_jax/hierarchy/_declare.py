"""Declaring a hierarchy: `Subsystem`, `Hierarchy` and its validation, the built
`CompiledHierarchy`."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import equinox as eqx
import numpy as np
from jax import Array

from ..model import AbstractComponent, CompiledModel, Group, Model, Sensor
from ._tables import _SEP, _alike, _paths, _suspends_component


class Subsystem:
    """A component of the top model with a constraint model of its inside.

    Args:
        component: the top-level component (its relations are the subsystem's aggregate
            constraints); it must also be among the `Hierarchy`'s components.
        model: the inside, a `Model` or a built `CompiledModel`, with its own
            components, sensors and groups.
        ports: {sub-model node: parent node}: every node of `component` bound to
            exactly one node of the sub-model.
        shared: {sub-model sensor: parent sensor}: sub-model sensors that are the
            parent's sensor (same reading, same σ), at a port bound to its node.
    """

    def __init__(
        self,
        component: AbstractComponent,
        model: Model | CompiledModel,
        ports: Mapping[str, str] | Sequence[tuple[str, str]],
        shared: Mapping[str, str] | None = None,
    ):
        if not isinstance(component, AbstractComponent):
            raise ValueError(f"Subsystem component {component!r} is not a component.")
        name = component.name
        if isinstance(model, Hierarchy | CompiledHierarchy):
            raise ValueError(
                f"Subsystem {name!r}: its model is a hierarchy; one level of sub-models is "
                "supported: pass flatten(inner) as the model, or make the inner subsystems "
                "subsystems of the top model."
            )
        if not isinstance(model, Model | CompiledModel):
            raise ValueError(
                f"Subsystem {name!r}: model must be a Model or a built CompiledModel; "
                f"got {type(model).__name__}."
            )
        pairs = list(ports.items()) if isinstance(ports, Mapping) else list(ports)
        if not all(isinstance(p, tuple | list) and len(p) == 2 for p in pairs):
            raise ValueError(
                f"Subsystem {name!r}: ports must be {{sub-model node: parent node}}; got {ports!r}."
            )
        self.component, self.model = component, model
        self.ports = tuple((str(a), str(b)) for a, b in pairs)
        self.shared = tuple(dict(shared or {}).items())

    @property
    def name(self) -> str:
        return self.component.name


class CompiledHierarchy(eqx.Module):
    """A validated hierarchy: the top model, the sub-models, columns and path tables.

    levels: (top, sub_1, …) built models; `subsystem_names[j]` is sub-model j + 1's
    component in the top model. columns[l]: reading columns of level l's sensors (in
    its `sensor_names` order). entries[l]: level l's candidates (names or tuples).
    image[l][p]: index into entries[l] of path p's image (-1 none, -2 the whole level).
    """

    levels: tuple[CompiledModel, ...]
    subsystem_names: tuple[str, ...] = eqx.field(static=True)
    ports: tuple[tuple[tuple[str, str], ...], ...] = eqx.field(static=True)
    shared: tuple[tuple[tuple[str, str], ...], ...] = eqx.field(static=True)
    sensor_names: tuple[str, ...] = eqx.field(static=True)
    columns: tuple[tuple[int, ...], ...] = eqx.field(static=True)
    path_names: tuple[str, ...] = eqx.field(static=True)
    entries: tuple[tuple[tuple[str, ...], ...], ...] = eqx.field(static=True)
    image: tuple[tuple[int, ...], ...] = eqx.field(static=True)
    own_path: tuple[int, ...] = eqx.field(static=True)  # path index of each subsystem
    owner: tuple[int, ...] = eqx.field(static=True)  # per path: -1 top, j sub-model j's
    rivals: tuple[tuple[int, ...], ...] = eqx.field(static=True)  # top entries, see descend
    # Sub-models one diagnose call takes (equal but for component fields, which then go
    # in as per-trial params): per group its members and the (component, field) that differ.
    alike: tuple[tuple[tuple[int, ...], tuple[tuple[int, str], ...]], ...] = eqx.field(static=True)

    @property
    def top(self) -> CompiledModel:
        return self.levels[0]

    @property
    def subs(self) -> dict[str, CompiledModel]:
        return dict(zip(self.subsystem_names, self.levels[1:], strict=True))

    @property
    def n_sensors(self) -> int:
        return len(self.sensor_names)

    def level_readings(self, readings: Array, subsystem: str | None = None) -> np.ndarray:
        """[B, n] the columns of `readings` [B, n_sensors] that the top model (None) or
        sub-model `subsystem` reads, in its sensor order (shared columns repeat)."""
        names = (None, *self.subsystem_names)
        if subsystem not in names:
            raise ValueError(
                f"Unknown subsystem {subsystem!r}; subsystems are {list(self.subsystem_names)}."
            )
        return np.asarray(readings)[:, list(self.columns[names.index(subsystem)])]

    def __repr__(self) -> str:
        return (
            f"CompiledHierarchy(top {self.top!r}; subsystems {list(self.subsystem_names)}; "
            f"{self.n_sensors} sensors, {len(self.path_names)} paths)"
        )


class Hierarchy:
    """A top model whose components may be `Subsystem`s: `Hierarchy(...).build()`.

    Args as `Model` (components, sensors, groups of the top level), plus `subsystems`.
    """

    def __init__(
        self,
        components: Sequence[AbstractComponent],
        sensors: Sequence[Sensor] = (),
        groups: Sequence[Group] = (),
        subsystems: Sequence[Subsystem] = (),
    ):
        self.model = Model(components, sensors, groups)
        self.subsystems = tuple(subsystems)

    def build(self) -> CompiledHierarchy:
        """Validate and compile every level; ValueError naming what to fix."""
        top = self.model.build()
        subs, names = [], []
        for s in self.subsystems:
            if not isinstance(s, Subsystem):
                raise ValueError(
                    f"subsystems holds {s!r}: give Subsystem(component, model, ports)."
                )
            if s.name in names:
                raise ValueError(f"Subsystem {s.name!r} is given twice.")
            if s.name not in top.component_names:
                raise ValueError(
                    f"Subsystem {s.name!r} is not a component of the top model: add its "
                    "component to the Hierarchy's components."
                )
            c = top.components[top.component_names.index(s.name)]
            if c.inputs + c.outputs != s.component.inputs + s.component.outputs:
                raise ValueError(
                    f"Subsystem {s.name!r}: its component's nodes differ from those of the "
                    f"top model's component of that name: give the same component."
                )
            sub = s.model if isinstance(s.model, CompiledModel) else s.model.build()
            _check_ports(s.name, c, sub, s.ports)
            _check_shared(s.name, top, sub, dict(s.ports), s.shared)
            subs.append(sub)
            names.append(s.name)
        columns = [tuple(range(top.n_sensors))]
        sensor_names = list(top.sensor_names)
        for s, sub in zip(self.subsystems, subs, strict=True):
            shared = dict(s.shared)
            cols = []
            for sensor in sub.sensor_names:
                if sensor in shared:
                    cols.append(top.sensor_names.index(shared[sensor]))
                else:
                    cols.append(len(sensor_names))
                    sensor_names.append(f"{s.name}{_SEP}{sensor}")
            columns.append(tuple(cols))
        levels = (top, *subs)
        shared = tuple(s.shared for s in self.subsystems)
        paths, owner, entries, image = _paths(levels, tuple(names), shared)
        own = tuple(paths.index(n) for n in names)
        rivals = tuple(
            tuple(
                e
                for e, entry in enumerate(entries[0])
                if entry != (n,) and _suspends_component(top, entry, other_than=n)
            )
            for n in names
        )
        return CompiledHierarchy(
            levels=levels,
            subsystem_names=tuple(names),
            ports=tuple(s.ports for s in self.subsystems),
            shared=shared,
            sensor_names=tuple(sensor_names),
            columns=tuple(columns),
            path_names=paths,
            entries=entries,
            image=image,
            own_path=own,
            owner=owner,
            rivals=rivals,
            alike=_alike(subs, entries[1:]),
        )


def _check_ports(name: str, comp, sub: CompiledModel, ports) -> None:
    own = comp.inputs + comp.outputs
    bound: dict[str, str] = {}
    for sub_node, parent in ports:
        if sub_node not in sub.node_names:
            raise ValueError(
                f"Subsystem {name!r}: port {sub_node!r} is not a node of its model "
                f"(nodes {list(sub.node_names)})."
            )
        if sub_node in bound:
            raise ValueError(
                f"Subsystem {name!r}: sub-model node {sub_node!r} is bound twice "
                f"(to {bound[sub_node]!r} and {parent!r}); bind each port once."
            )
        if parent not in own:
            raise ValueError(
                f"Subsystem {name!r}: port {sub_node!r} is bound to {parent!r}, which is not "
                f"a node of its component (nodes {list(own)})."
            )
        if parent in bound.values():
            raise ValueError(
                f"Subsystem {name!r}: parent node {parent!r} is bound to two sub-model nodes; "
                "a parent node is one port."
            )
        bound[sub_node] = parent
    missing = [p for p in own if p not in bound.values()]
    if missing:
        raise ValueError(
            f"Subsystem {name!r}: its component's node(s) {missing} are bound to no node of "
            "the sub-model: every port of the component needs one."
        )


def _check_shared(name: str, top: CompiledModel, sub: CompiledModel, ports, shared) -> None:
    used: set[str] = set()
    for sub_sensor, parent in shared:
        if sub_sensor not in sub.sensor_names:
            raise ValueError(
                f"Subsystem {name!r}: shared names {sub_sensor!r}, not a sensor of its model "
                f"(sensors {list(sub.sensor_names)})."
            )
        if parent not in top.sensor_names:
            raise ValueError(
                f"Subsystem {name!r}: shared maps {sub_sensor!r} to {parent!r}, not a sensor "
                f"of the top model (sensors {list(top.sensor_names)[:6]}…)."
            )
        if parent in used:
            raise ValueError(f"Subsystem {name!r}: parent sensor {parent!r} is shared twice.")
        used.add(parent)
        i, k = sub.sensor_names.index(sub_sensor), top.sensor_names.index(parent)
        node = sub.node_names[sub.sensor_node[i]]
        parent_node = top.node_names[top.sensor_node[k]]
        if ports.get(node) != parent_node:
            raise ValueError(
                f"Subsystem {name!r}: shared sensor {sub_sensor!r} is at {node!r}, which is not "
                f"the port bound to {parent!r}'s node {parent_node!r}."
            )
        if not np.isclose(float(sub.sensor_sigma[i]), float(top.sensor_sigma[k])):
            raise ValueError(
                f"Subsystem {name!r}: shared sensor {sub_sensor!r} has sigma "
                f"{float(sub.sensor_sigma[i])} but {parent!r} has {float(top.sensor_sigma[k])}: "
                "one reading has one sigma."
            )
