"""A built model's sensors and groups as declarations again, for building a changed model.

    sensors = [s._replace(sigma=0.02) if s.name == "gps_x" else s for s in sensors_of(model)]
    groups = groups_of(model, {"accel_x": ("accel_set",)})  # a member renamed
    changed = Model(model.components, sensors, groups, nodes=model.node_names).build()

Shared by `hierarchy.flatten` (sub-model sensors and groups renamed "sub/name", a
subsystem in a top group replaced by its parts) and `LowLevelStage` (a redundant set's
sensors replaced by one fused sensor, in the groups too). Host-side Python, before the
border (STYLE 1): what comes back is plain `Sensor` and `Group` tuples.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from ._compiled import CompiledModel, Group, Sensor

__all__ = ["groups_of", "sensors_of"]


def sensors_of(model: CompiledModel) -> list[Sensor]:
    """The model's sensors as `Sensor(name, node name, σ)`, in its sensor order."""
    return [
        Sensor(name, model.node_names[node], float(sigma))
        for name, node, sigma in zip(
            model.sensor_names, model.sensor_node, model.sensor_sigma, strict=True
        )
    ]


def groups_of(
    model: CompiledModel, replace: Mapping[str, Sequence[str]] | None = None
) -> list[Group]:
    """The model's groups as `Group(name, members)`, in its group order, each member
    object replaced by the names `replace[member]` (itself where not named), a name
    that comes twice kept once, at its first place."""
    replace = replace or {}
    groups = []
    for name, members in zip(model.group_names, model.group_members, strict=True):
        names: list[str] = []
        for i in members:
            obj = model.object_names[i]
            names += [n for n in replace.get(obj, (obj,)) if n not in names]
        groups.append(Group(name, tuple(names)))
    return groups
