"""Hierarchical models: subsystems with constraint models of their own (thesis §2.2.3,
Appendix B `ModelSwitchLevel`, §5.2).

    pump_gain = Gain("pump", "power", "flow", k=6.0)             # the top-level aggregate
    inside = Model(
        [Gain("motor", "in", "speed", 2.0), Gain("impeller", "speed", "out", 3.0)],
        [Sensor("p_in", "in", 0.01), Sensor("speed", "speed", 0.01), Sensor("q_out", "out", 0.01)],
    )
    pump = Subsystem(pump_gain, inside, ports={"in": "power", "out": "flow"},
                     shared={"p_in": "power_sensor", "q_out": "flow_sensor"})
    sensors = [Sensor("power_sensor", "power", 0.01), Sensor("flow_sensor", "flow", 0.01),
               Sensor("out_sensor", "out", 0.01)]
    h = Hierarchy([pump_gain, Gain("pipe", "flow", "out", 0.5)], sensors,
                  subsystems=[pump]).build()
    d = diagnose_hierarchy(h, readings, pfa=0.01)   # readings [B, len(h.sensor_names)]
    d.suspect_names(0)                               # e.g. ["pump/impeller"]

"A top level model may have components representing subsystems so that a fault could
first be isolated to a subsystem. Lower level constraint models within this component
could then be used to further isolate the failure." A `Subsystem` is a component of the
top model (its relations are the subsystem's aggregate constraints) together with a
model of its inside, whose boundary nodes (`ports`) are bound to the component's nodes.

Readings. One array [B, n_sensors] in `CompiledHierarchy.sensor_names` order: the top
model's sensors, then each subsystem's own sensors, named "sub/sensor". A sub-model
sensor listed in `shared` ({sub sensor: parent sensor}) reads the parent sensor's column
(one physical sensor seen by both levels: it must sit at a port bound to the parent
sensor's node and have its σ); every other sub-model sensor has a column of its own.

Diagnosis (`diagnose_hierarchy`), per trial, every step batched (no loop over trials):

1. The top model is diagnosed on its columns ("singles" candidates).
2. Descent. Sub-model s is diagnosed on the trials where it is needed: by default
   (`descend="suspect"`) every trial where s's component is a top-level suspect;
   `descend="isolated"` (the thesis's literal rule: "if a fault is isolated to a single
   component that contains a sublevel constraint model") only where no other top-level
   suspect suspends a component (co-suspect sensors allowed). Trials that need no
   sub-model never reach it, and a sub-model no trial needs is not run. Those rows are
   gathered into one batch, padded (by repetition) to a power of two of at least 256
   rows so that few batch shapes compile, and, in the one-pass mode, isolated in blocks
   of 256 trials (the engine's default block for a small model, 4096, would make a few
   rows costly; a `chunk` argument overrides it). Sub-models that differ only in their components'
   parameters (the eleven thrusters' valve and chamber, but for the force directions)
   are diagnosed in one call: their rows stacked, each row carrying its own sub-model's
   differing fields as per-trial `params` (`CompiledHierarchy.alike`).
3. Combination over *paths*: the top model's candidate names ("thruster_5", "gps") and
   each sub-model's candidates as "sub/name" ("thruster_5/valve"); a shared sensor is
   one path, named by its parent sensor. A path's *image* at a level is the set of that
   level's objects it suspends: "pump/impeller" is {pump} at the top and {impeller} in
   the pump; "flow_sensor" is {flow_sensor} at the top and {q_out} in the pump; "pipe"
   is nothing in the pump; a top path that suspends the pump suspends the whole pump
   model. A path is a suspect iff the top detected and, at every level diagnosed on
   that trial, the level detected nothing, or its image is the whole level, or its
   image is a suspect there (an image no single candidate matches is added to that
   level's candidates); a sub-model's own paths ("pump/...") moreover need it to have
   run and detected on that trial. So a suspect explains every inconsistency seen at
   every level: the top level's redundancy (readings beyond the subsystem's ports)
   removes port-sensor suspects of a sub-model, and a sub-model's inconsistency removes
   top-level suspects outside it.
4. The subsystem's own path. Where the sub-model detected and some path it can confirm
   (an image that is one of its candidates: an inner part, or a shared port sensor)
   survives, the path "s" is replaced by the survivors. Where the sub-model finds
   nothing inconsistent, or none of its candidates survives, "s" keeps its top-level
   verdict: the fault lies in the subsystem as a whole, and its inside cannot say where
   (e.g. a port without a reading, or too few internal sensors).

`detected` is the top model's (a sub-model runs only on top-detected trials, so its
detections add none). `candidates_evaluated` [B] counts the suspension masks evaluated
per trial: the top model's on its detected trials, plus a sub-model's on the trials
where it ran and detected (a detection pass alone counts 0), for comparison with the
flat model's count.

When it equals the flat model. `flatten(h)` is the same system as one model (each
subsystem component replaced by its inside). If every port node of a descended
subsystem holds a sensor the sub-model shares, the aggregate relation is the exact
composition of its inside, and the fault is seen at the top level, the hierarchical
suspects equal the flat model's suspects, noise-free; under noise they can differ on
trials near a threshold, because the tests at a port node are split between the levels
(e.g. two dof-1 tests instead of one dof-2). They differ by construction where the top
level cannot see the fault (an internal sensor fault, or a compensating pair inside:
nothing descends), or where a port node has no sensor (the sub-model lacks the value
the rest of the parent model propagates there, so it isolates less, and "s" stays).

Choices: "singles" candidates at every level (plus the images that need a candidate of
their own); one level of sub-models (a sub-model that is itself a `Hierarchy` is
refused: flatten it first, or lift its subsystems to the top); `pfa` a scalar for every
level's node tests, or {node path: pfa} with sub-level nodes as "sub/node" (the
sub-model's node names, ports included), others 0.01; `params` {component path:
{field: [B, ...]}}, sub-level components as "sub/name"; other keyword arguments (`mode`,
`method`, `chunk`, `compact`, `devices`) go to every level's `scs_jax.diagnose`.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import numpy as np
from jax import Array

from .engine import Diagnosis, diagnose
from .model import AbstractComponent, CompiledModel, Group, Model, Relation, Sensor
from .modes import OnePass
from .suspensions import candidate_masks

__all__ = [
    "CompiledHierarchy",
    "HierarchicalDiagnosis",
    "Hierarchy",
    "Subsystem",
    "diagnose_hierarchy",
    "flatten",
]

_SUB_BLOCK = 256  # trials per sub-model isolation block, and the least padded batch
_NONE, _WHOLE = -1, -2  # a path's image at a level: no object of it / the whole level
_SEP = "/"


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


def _differing(a: CompiledModel, b: CompiledModel) -> set[tuple[int, str]] | None:
    """The (component, field) params in which b differs from a, or None when b differs
    otherwise (structure, names, σ, or a field that is not a per-trial parameter)."""
    if jax.tree.structure(a) != jax.tree.structure(b):
        return None
    fields = [
        (i, f)
        for i, names in enumerate(a.param_fields)
        for f in names
        if not np.array_equal(getattr(a.components[i], f), getattr(b.components[i], f))
    ]
    swapped = a
    if fields:
        swapped = eqx.tree_at(
            lambda m: [getattr(m.components[i], f) for i, f in fields],
            a,
            [getattr(b.components[i], f) for i, f in fields],
        )
    pairs = zip(jax.tree.leaves(swapped), jax.tree.leaves(b), strict=True)
    if all(np.shape(x) == np.shape(y) and np.array_equal(x, y) for x, y in pairs):
        return set(fields)
    return None


def _alike(subs, entries):
    groups: list[tuple[list[int], set]] = []
    for j, m in enumerate(subs):
        for members, fields in groups:
            diff = _differing(subs[members[0]], m)
            if diff is not None and entries[j] == entries[members[0]]:
                members.append(j)
                fields |= diff
                break
        else:
            groups.append(([j], set()))
    return tuple((tuple(m), tuple(sorted(f))) for m, f in groups)


def _suspends_component(top: CompiledModel, entry: tuple[str, ...], other_than: str) -> bool:
    """Whether a top-level candidate suspends some component other than `other_than`."""
    n_comp = len(top.component_names)
    return any(
        i < n_comp and top.component_names[i] != other_than
        for m in entry
        for i in top.object_index(m)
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


def _paths(levels, names, shared):
    """Path names, their owners (-1 top, j sub-model j), each level's candidate entries,
    and each path's image per level."""
    top = levels[0]
    cands = [list(candidate_masks(m, "singles")[0]) for m in levels]
    masks = [list(candidate_masks(m, "singles")[1]) for m in levels]
    entries = [[(c,) for c in cs] for cs in cands]
    index = [{frozenset(np.flatnonzero(mk)): e for e, mk in enumerate(ms)} for ms in masks]
    to_sub = [{p: s for s, p in sh} for sh in shared]  # parent sensor -> sub sensor
    to_top = [dict(sh) for sh in shared]

    def entry_of(level: int, objects: set[int]) -> int:
        if not objects:
            return _NONE
        key = frozenset(objects)
        if key not in index[level]:
            model = levels[level]
            entries[level].append(tuple(model.object_names[i] for i in sorted(objects)))
            index[level][key] = len(entries[level]) - 1
        return index[level][key]

    paths, owner, images = [], [], []  # images: per path, {level: objects or _WHOLE}
    for c, mk in zip(cands[0], masks[0], strict=True):
        objs = {top.object_names[i] for i in np.flatnonzero(mk)}
        img = {0: set(np.flatnonzero(mk))}
        for j, sub in enumerate(levels[1:]):
            if names[j] in objs:
                img[j + 1] = _WHOLE
            else:
                img[j + 1] = {sub.object_names.index(to_sub[j][o]) for o in objs if o in to_sub[j]}
        paths.append(c)
        owner.append(-1)
        images.append(img)
    for j, sub in enumerate(levels[1:]):
        n_comp = len(sub.component_names)
        for c, mk in zip(cands[j + 1], masks[j + 1], strict=True):
            objs = [sub.object_names[i] for i in np.flatnonzero(mk)]
            parents = {to_top[j][o] for o in objs if o in to_top[j]}
            if len(objs) == 1 and parents:
                continue  # a shared sensor: the parent sensor's path
            top_objs = {top.object_names.index(p) for p in parents}
            if any(i < n_comp for i in np.flatnonzero(mk)):
                top_objs.add(top.object_names.index(names[j]))
            img = {0: top_objs, j + 1: set(np.flatnonzero(mk))}
            for k, other in enumerate(levels[1:]):
                if k != j:
                    img[k + 1] = {
                        other.object_names.index(to_sub[k][p]) for p in parents if p in to_sub[k]
                    }
            paths.append(f"{names[j]}{_SEP}{c}")
            owner.append(j)
            images.append(img)
    if len(set(paths)) != len(paths):
        dup = next(p for p in paths if paths.count(p) > 1)
        raise ValueError(
            f"Path {dup!r} names both a top-level object and a sub-model object: rename one "
            f"(sub-model objects are reported as 'subsystem{_SEP}name')."
        )
    image = tuple(
        tuple(
            img[level] if isinstance(img[level], int) else entry_of(level, img[level])
            for img in images
        )
        for level in range(len(levels))
    )
    return tuple(paths), tuple(owner), tuple(tuple(e) for e in entries), image


class HierarchicalDiagnosis(eqx.Module):
    """Result of `diagnose_hierarchy` (arrays lead with the batch axis B).

    detected [B]: the top model detects.
    suspects [B, n_paths]: see the module docstring; named by `path_names`.
    isolated [B]: at least one suspect.
    candidates_evaluated [B] int: suspension masks evaluated for that trial.
    descended [B, n_subsystems]: where each sub-model was diagnosed.
    top: the top model's Diagnosis [B] (its candidates: `CompiledHierarchy.entries[0]`).
    subs: {subsystem: its sub-model's Diagnosis on the rows `flatnonzero(descended[:, j])`,
        in order, or None where no trial descended}.
    """

    detected: Array
    suspects: Array
    isolated: Array
    candidates_evaluated: Array
    descended: Array
    top: Diagnosis
    subs: dict[str, Diagnosis | None]
    path_names: tuple[str, ...] = eqx.field(static=True)
    subsystem_names: tuple[str, ...] = eqx.field(static=True)

    def suspect_names(self, trial: int) -> list[str]:
        """Path names of the suspects of one trial (IndexError outside the batch)."""
        n = self.suspects.shape[0]
        if not isinstance(trial, int | np.integer) or not -n <= trial < n:
            raise IndexError(f"trial {trial!r} is outside this batch of {n} trials.")
        row = np.asarray(self.suspects[int(trial)])
        return [p for p, s in zip(self.path_names, row, strict=True) if s]


def _split(value, h: CompiledHierarchy) -> list:
    """A {path: v} mapping split into one mapping per level ("sub/x" -> level sub, "x")."""
    out = [{} for _ in h.levels]
    for key, v in value.items():
        head, _, rest = str(key).partition(_SEP)
        if rest and head in h.subsystem_names:
            out[1 + h.subsystem_names.index(head)][rest] = v
        else:
            out[0][key] = v
    return out


def _level_ok(diag: Diagnosis, image: np.ndarray) -> np.ndarray:
    """[rows, n_paths]: the level has no complaint against each path on each row."""
    suspects = np.asarray(diag.suspects)[:, np.maximum(image, 0)]
    ok = np.where(image >= 0, suspects, image == _WHOLE)
    return ok | ~np.asarray(diag.detected)[:, None]


def diagnose_hierarchy(
    h: CompiledHierarchy,
    readings: Array,
    *,
    pfa: float | Mapping[str, float] = 0.01,
    descend: str = "suspect",
    params: Mapping[str, Mapping[str, Any]] | None = None,
    **kwargs: Any,
) -> HierarchicalDiagnosis:
    """Diagnose the top model, then each suspected subsystem's inside (module docstring).

    Args:
        h: a built hierarchy (`Hierarchy(...).build()`).
        readings: [B, n_sensors] in `h.sensor_names` order; NaN = missing.
        pfa: one P(FA) for every node test of every level, or {node path: pfa}
            ("flow", "pump/speed"); unnamed nodes 0.01.
        descend: "suspect" (default): descend into a subsystem on every trial where it
            is a top-level suspect; "isolated": only where no other top-level suspect
            suspends a component (the thesis's rule).
        params: per-trial component fields {component path: {field: [B, ...]}}.
        **kwargs: `mode`, `method`, `chunk`, `compact`, `devices` for `scs_jax.diagnose`.
    """
    if not isinstance(h, CompiledHierarchy):
        raise ValueError(f"h must be a built hierarchy (Hierarchy(...).build()); got {type(h)}.")
    if descend not in ("suspect", "isolated"):
        raise ValueError(f"descend must be 'suspect' or 'isolated'; got {descend!r}.")
    bad = sorted(set(kwargs) & {"test", "candidates", "pfa"})
    if bad:
        raise ValueError(
            f"diagnose_hierarchy sets {bad[0]!r} itself (chi-square tests, 'singles' "
            "candidates at every level): leave it out."
        )
    readings = np.asarray(readings)
    if readings.ndim != 2 or readings.shape[1] != h.n_sensors:
        raise ValueError(
            f"readings must have shape [batch, n_sensors={h.n_sensors}] (h.sensor_names: "
            f"top sensors, then 'subsystem/sensor'); got {readings.shape}."
        )
    if isinstance(pfa, Mapping):
        pfas = _split(pfa, h)
    elif np.ndim(pfa) == 0:
        pfas = [pfa] * len(h.levels)
    else:
        raise ValueError(
            f"pfa must be a scalar or a {{node path: pfa}} mapping; got shape {np.shape(pfa)}."
        )
    params = _split(params or {}, h)
    for (k, p), level in zip(enumerate(params), h.levels, strict=True):
        unknown = [c for c in p if c not in level.component_names]
        if unknown:
            where = "the top model" if k == 0 else f"subsystem {h.subsystem_names[k - 1]!r}"
            raise ValueError(
                f"params names unknown component {unknown[0]!r} of {where}; name sub-model "
                f"components as 'subsystem{_SEP}component'."
            )

    top = diagnose(
        h.top,
        readings[:, list(h.columns[0])],
        pfa=pfas[0],
        candidates=h.entries[0],
        params=params[0],
        **kwargs,
    )
    detected = np.asarray(top.detected)
    owner = np.asarray(h.owner)
    top_suspects = np.asarray(top.suspects)
    own = [h.entries[0].index((name,)) for name in h.subsystem_names]
    descended = top_suspects[:, own].copy()  # [B, n_subsystems]
    if descend == "isolated":
        for j, rivals in enumerate(h.rivals):
            if rivals:
                descended[:, j] &= ~top_suspects[:, list(rivals)].any(axis=1)
    subs: dict[str, Diagnosis | None] = dict.fromkeys(h.subsystem_names)
    for members, fields in h.alike:
        buckets: list[tuple[Any, list[int]]] = []  # members with equal pfa share a call
        for j in members:
            if descended[:, j].any():
                same = next((b for b in buckets if b[0] == pfas[j + 1]), None)
                if same is None:
                    buckets.append((pfas[j + 1], [j]))
                else:
                    same[1].append(j)
        for pfa_j, js in buckets:
            rows = [np.flatnonzero(descended[:, j]) for j in js]
            found = _diagnose_alike(h, js, rows, fields, readings, params, pfa_j, kwargs)
            subs.update((h.subsystem_names[j], d) for j, d in zip(js, found, strict=True))

    image = [np.asarray(im) for im in h.image]
    # A sub-model's own paths need it to have run and detected (else the subsystem stays).
    ok = detected[:, None] & _level_ok(top, image[0]) & (owner < 0)
    evaluated = detected * len(h.entries[0])
    confirmed = np.zeros_like(descended)  # the sub-model ran and detected
    for j, name in enumerate(h.subsystem_names):
        d = subs[name]
        if d is None:
            continue
        rows = np.flatnonzero(descended[:, j])
        sub_detected = np.asarray(d.detected)
        confirmed[rows, j] = sub_detected
        mine = (owner == j)[None, :]
        ok[rows] = np.where(mine, detected[rows, None] & sub_detected[:, None], ok[rows])
        ok[rows] &= _level_ok(d, image[j + 1])
        evaluated[rows] += sub_detected * len(h.entries[j + 1])
    suspects = ok
    for j in range(len(h.subsystem_names)):
        inner = image[j + 1] >= 0  # paths the sub-model itself can confirm
        replaced = confirmed[:, j] & suspects[:, inner].any(axis=1)
        suspects[:, h.own_path[j]] &= ~replaced
    return HierarchicalDiagnosis(
        detected=detected,
        suspects=suspects,
        isolated=suspects.any(axis=1),
        candidates_evaluated=evaluated,
        descended=descended,
        top=top,
        subs=subs,
        path_names=h.path_names,
        subsystem_names=h.subsystem_names,
    )


def _diagnose_alike(h, js, rows, fields, readings, params, pfa, kwargs) -> list[Diagnosis]:
    """Sub-models `js` (alike) on their descended `rows`, as one diagnose call of the
    first one: rows stacked, each row carrying its own sub-model's differing fields
    (and the user's params) as per-trial params; padded to a power of two of at least
    `_SUB_BLOCK` rows (few batch shapes, so few compilations), isolated in blocks of
    `_SUB_BLOCK` (the engine's default block, 4096 trials for a small model, would make
    a few gathered rows costly). Split back per sub-model."""
    model = h.levels[js[0] + 1]
    x = np.concatenate(
        [readings[r][:, list(h.columns[j + 1])] for j, r in zip(js, rows, strict=True)]
    )
    wanted = set(fields) | {
        (model.component_names.index(c), f)
        for j in js
        for c, fs in params[j + 1].items()
        for f in fs
    }
    p: dict[str, dict[str, np.ndarray]] = {}
    for i, f in sorted(wanted):
        comp = model.component_names[i]
        parts = []
        for j, r in zip(js, rows, strict=True):
            given = params[j + 1].get(comp, {})
            if f in given:
                parts.append(np.asarray(given[f])[r])
            else:
                value = np.asarray(getattr(h.levels[j + 1].components[i], f))
                parts.append(np.broadcast_to(value, (r.size, *value.shape)))
        p.setdefault(comp, {})[f] = np.concatenate(parts)
    n = x.shape[0]
    size = max(_SUB_BLOCK, 1 << (n - 1).bit_length())
    pad = np.concatenate([np.arange(n), np.full(size - n, n - 1)])
    x, p = x[pad], jax.tree.map(lambda a: a[pad], p)
    mode = kwargs.get("mode", "one_pass")
    one_pass = mode in (None, "one_pass") or isinstance(mode, OnePass)
    kw = ({"chunk": _SUB_BLOCK} if one_pass else {}) | kwargs
    d = diagnose(model, x, pfa=pfa, candidates=h.entries[js[0] + 1], params=p, **kw)
    d = jax.tree.map(np.asarray, d)
    bounds = np.cumsum([0] + [r.size for r in rows])
    return [
        jax.tree.map(lambda a, lo=lo, hi=hi: a[lo:hi], d)
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)
    ]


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
    sensors = [
        Sensor(n, top.node_names[top.sensor_node[i]], float(top.sensor_sigma[i]))
        for i, n in enumerate(top.sensor_names)
    ]
    for name, (sub, nodes, objects) in inside.items():
        shared = dict(h.shared[h.subsystem_names.index(name)])
        sensors += [
            Sensor(objects[n], nodes[sub.node_names[k]], float(sigma))
            for n, k, sigma in zip(sub.sensor_names, sub.sensor_node, sub.sensor_sigma, strict=True)
            if n not in shared
        ]
    groups = []
    for g, members in zip(top.group_names, top.group_members, strict=True):
        names: list[str] = []
        for i in members:
            o = top.object_names[i]
            new = [inside[o][2][c] for c in inside[o][0].component_names] if o in inside else [o]
            names += [n for n in new if n not in names]
        groups.append(Group(g, tuple(names)))
    for name, (sub, _, objects) in inside.items():
        for g, members in zip(sub.group_names, sub.group_members, strict=True):
            groups.append(
                Group(f"{name}{_SEP}{g}", tuple(objects[sub.object_names[i]] for i in members))
            )
    return Model(comps, sensors, groups).build()
