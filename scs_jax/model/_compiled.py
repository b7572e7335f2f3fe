"""The built model and its parts: sensors, groups, relation specs, `CompiledModel`.

`Model.build` (`scs_jax.model._model`) makes these; the kernels read them. Nothing
here is traced.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._components import AbstractComponent
from ._lint import shared_readings


class SharedReadingWarning(UserWarning):
    """A node's values share a reading: the one-pass test there over-alarms."""


class NodeNameWarning(UserWarning):
    """A port name that looks like a typo: a node some component reads, that nothing
    else writes and no sensor measures, named like another node (`Model.build`, when
    `nodes=` is not given)."""


class RedundancyWarning(UserWarning):
    """Nothing can ever be detected: the model has no sensors, or (one-pass mode) no
    node can ever hold two values (`diagnose` / `detect`)."""


class Sensor(NamedTuple):
    """A sensor at `node` with standard deviation `sigma` ≥ 0 (0: an exact reading)."""

    name: str
    node: str
    sigma: float


class Group(NamedTuple):
    """Objects (components and/or sensors) suspended together, e.g. the GPS axes."""

    name: str
    members: tuple[str, ...]


class SourceSpec(NamedTuple):
    """Where relation k's value for one source node comes from (static)."""

    node: int
    sensors: tuple[int, ...]  # sensors at the node, declaration order
    relations: tuple[int, ...]  # relations into the node from other components


class RelationSpec(NamedTuple):
    id: int  # declaration order: value id n_sensors + id at the target node
    component: int
    local: int  # index into component.relations()
    label: str  # "component: a, b -> c"
    target: int
    sources: tuple[SourceSpec, ...]
    forward: bool = True  # target is one of the component's outputs (a constraint of its own)


class CompiledModel(eqx.Module):
    """A validated model: components (arrays are leaves), sensor σ, static schedule.

    Object index space, used by suspension masks: components first, then sensors.
    """

    components: tuple[AbstractComponent, ...]
    sensor_sigma: jax.Array  # [n_sensors]
    node_names: tuple[str, ...] = eqx.field(static=True)
    sensor_names: tuple[str, ...] = eqx.field(static=True)
    component_names: tuple[str, ...] = eqx.field(static=True)
    group_names: tuple[str, ...] = eqx.field(static=True)
    group_members: tuple[tuple[int, ...], ...] = eqx.field(static=True)
    sensor_node: tuple[int, ...] = eqx.field(static=True)
    relations: tuple[RelationSpec, ...] = eqx.field(static=True)  # in schedule order
    slots: tuple[tuple[int, ...], ...] = eqx.field(static=True)  # per node: value ids
    param_fields: tuple[tuple[str, ...], ...] = eqx.field(static=True)
    # Why one-pass propagation cannot order the relations (None: it can). Such a model
    # builds and runs in mode="global"; the one-pass mode refuses it with this message.
    loop: str | None = eqx.field(static=True, default=None)
    # Why nothing can ever be detected (no sensors, in any mode; otherwise
    # no node can hold two values under one-pass propagation; None: some node can).
    # `diagnose` and `detect` warn with it (RedundancyWarning).
    undetectable: str | None = eqx.field(static=True, default=None)

    @property
    def object_names(self) -> tuple[str, ...]:
        return self.component_names + self.sensor_names

    @property
    def candidate_names(self) -> tuple[str, ...]:
        """Default candidates: every component, every sensor, every group."""
        return self.object_names + self.group_names

    @property
    def n_nodes(self) -> int:
        return len(self.node_names)

    @property
    def n_sensors(self) -> int:
        return len(self.sensor_names)

    @property
    def n_objects(self) -> int:
        return len(self.component_names) + len(self.sensor_names)

    @property
    def max_dof(self) -> int:
        return max((len(s) for s in self.slots), default=1) - 1

    def node_index(self, name: str) -> int:
        if name not in self.node_names:
            raise ValueError(
                f"Unknown node {name!r}; the model's nodes are {list(self.node_names)}."
            )
        return self.node_names.index(name)

    def object_index(self, name: str) -> tuple[int, ...]:
        """Object indices a candidate name suspends (a group: all its members)."""
        if name in self.group_names:
            return self.group_members[self.group_names.index(name)]
        if name in self.object_names:
            return (self.object_names.index(name),)
        raise ValueError(
            f"Unknown candidate {name!r}: name a component, sensor or group of the model "
            f"({len(self.candidate_names)} known, e.g. {list(self.candidate_names[:5])})."
        )

    def lint(self) -> list[str]:
        """Warnings for the one-pass mode: nodes whose values share a reading through
        several paths (correlated values, so the node's false-alarm rate exceeds its
        P(FA); `build` warns of the certain ones with `SharedReadingWarning`)."""
        return [r.message() for r in shared_readings(self)]

    def __repr__(self) -> str:
        return (
            f"CompiledModel({len(self.component_names)} components, {self.n_sensors} sensors, "
            f"{len(self.group_names)} groups, {self.n_nodes} nodes, "
            f"{len(self.relations)} relations{', with a loop' if self.loop else ''})"
        )

    def summary(self) -> str:
        """A text summary: sizes, every node's values and dof (one-pass, all values
        available), and warnings (nodes never tested, sensors that add nothing, a loop,
        shared readings)."""
        from ._families import families

        n_kinds = len(families(self, jnp.result_type(float)).kinds)
        readers = {src.node for spec in self.relations for src in spec.sources}
        lines = [
            repr(self),
            f"{n_kinds} kinds of relation; {len(self.candidate_names)} default candidates "
            f"(components, sensors, groups); nodes tested: "
            f"{sum(len(v) >= 2 for v in self.slots)} of {self.n_nodes}",
            "",
            f"{'node':<24} {'values':>6} {'dof':>4}  sensors",
        ]
        warnings = []
        for v, name in enumerate(self.node_names):
            values = len(self.slots[v])
            sensors = [self.sensor_names[k] for k in self.slots[v] if k < self.n_sensors]
            lines.append(f"{name:<24} {values:>6} {max(values - 1, 0):>4}  {', '.join(sensors)}")
            if values == 0:
                warnings.append(f"node {name!r} has no value (no sensor, no relation into it)")
            elif values == 1:
                warnings.append(f"node {name!r} has one value: it is never tested")
            if values == len(sensors) == 1 and v not in readers:
                warnings.append(
                    f"sensor {sensors[0]!r} adds nothing: no other value at {name!r} to check "
                    "it against, and no relation reads it"
                )
        if self.loop:
            warnings.append(self.loop)
        warnings += self.lint()
        lines += ["", "warnings:" if warnings else "warnings: none"]
        lines += [f"  - {w}" for w in warnings]
        return "\n".join(lines)

    def with_sigma(self, **sigmas: float) -> CompiledModel:
        """A copy with some sensors' σ replaced, by sensor name."""
        sig = np.asarray(self.sensor_sigma).copy()
        for name, s in sigmas.items():
            if name not in self.sensor_names:
                raise ValueError(f"Unknown sensor {name!r}; sensors are {list(self.sensor_names)}.")
            _check_sigma(name, s)
            sig[self.sensor_names.index(name)] = s
        return eqx.tree_at(lambda m: m.sensor_sigma, self, jnp.asarray(sig))


def _group(g) -> Group:
    name, members = g[0], g[1]
    if isinstance(members, str):
        raise TypeError(
            f"Group {name!r}: members must be a tuple of names; got the string {members!r} "
            f"(a string would be read letter by letter): write ({members!r},)."
        )
    return Group(name, tuple(members))


def _check_sigma(name: str, sigma) -> None:
    if isinstance(sigma, str | bytes) or np.asarray(sigma).dtype.kind not in "iuf":
        raise TypeError(
            f"Sensor {name!r}: sigma must be a number (a standard deviation >= 0, 0 for an "
            f"exact reading); got {sigma!r}."
        )
    s = np.asarray(sigma, dtype=float)
    if s.shape != () or not np.isfinite(s) or s < 0:
        raise ValueError(
            f"Sensor {name!r}: sigma must be a finite standard deviation >= 0 "
            f"(0 for an exact reading); got {sigma!r}."
        )
