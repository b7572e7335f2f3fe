"""Planned isolation: each candidate recomputes only what its suspension changes.

Build step (Python, cached): `plan` finds the relations and nodes a suspension mask
can change; everything else keeps its unsuspended value bit for bit. `schedule` sorts
the candidates into *bases* (evaluated from the unsuspended values) and *composed*
pairs of objects whose two singles are bases. A pair {a, b} is exact from its singles:
a relation changed by a alone reads nothing b changes (else b's closure would hold it),
so it has a's value; only relations both change (R_a ∩ R_b) are recomputed, and only
nodes both change (N_a ∩ N_b) are tested jointly. Other nodes take a's, b's or the
unsuspended verdict.

The kernel works on trials as the last axis (`_lanes`); per-node verdicts of
the bases are packed into uint32 words so that a pair's verdict is a few word ops.
"""

from __future__ import annotations

from collections import ChainMap
from collections.abc import Mapping
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from ...consistency import AbstractConsistencyTest
from ...model import CompiledModel, cast
from ._lanes import Lanes

__all__ = ["Composed", "Plan", "Schedule", "composes", "isolate", "plan", "schedule"]


class Plan(NamedTuple):
    """What one suspension can change (static)."""

    suspended: tuple[int, ...]  # object ids
    relations: tuple[int, ...]  # positions in model.relations (schedule order)
    nodes: tuple[int, ...]  # nodes whose value set can change


class Composed(NamedTuple):
    """A pair evaluated from two bases' results (static)."""

    a: int  # base indices
    b: int
    relations: tuple[int, ...]  # positions changed by both: recomputed jointly
    nodes: tuple[int, ...]  # nodes changed by both: tested jointly


class Schedule(NamedTuple):
    """Every candidate as a base or a composed pair; `rows[i]` is candidate i's row
    in (bases, then composed)."""

    bases: tuple[Plan, ...]
    composed: tuple[Composed, ...]
    rows: tuple[int, ...]

    @property
    def units(self) -> int:
        """Relation evaluations + node tests the kernel unrolls beyond the unsuspended
        run: its compile time and memory grow with this."""
        n = sum(len(b.relations) + len(b.nodes) for b in self.bases)
        return n + sum(len(c.relations) + len(c.nodes) for c in self.composed)


def plan(model: CompiledModel, mask: np.ndarray, complete: bool = False) -> Plan:
    """The relations and nodes a suspension mask can affect (build-time closure).

    By default the closure holds for any trial: a change travels on through a node
    with sensors too, since a reading may be missing (NaN) and the node then falls back
    on relation messages. `complete=True` is the closure for trials whose readings are
    all finite: a node with an unsuspended sensor then stops every change (sensor
    preference), so the closure stays local (a chain of n sensed gains: O(1) per
    candidate instead of O(n)).
    """
    n_comp = len(model.component_names)
    off = set(np.flatnonzero(mask).tolist())
    off_sensors = {i - n_comp for i in off if i >= n_comp}
    g = _graph(model)
    # The closure, by a walk from what the suspension touches (the model is acyclic,
    # so this is the fixpoint a pass in schedule order would find).
    todo = [p for c in off if c < n_comp for p in g.of_component[c]]
    todo += [p for s in off_sensors for p in g.reading_sensor[s]]
    changed: set[int] = set()
    while todo:
        pos = todo.pop()
        if pos in changed:
            continue
        changed.add(pos)
        for reader, sensed in g.reading[model.relations[pos].id]:
            # With complete readings, an unsuspended sensor at the node is what it reads.
            if reader not in changed and not (complete and sensed):
                todo.append(reader)
    order = sorted(changed)
    nodes = {model.sensor_node[s] for s in off_sensors}
    nodes |= {model.relations[p].target for p in order}
    return Plan(tuple(sorted(off)), tuple(order), tuple(sorted(nodes)))


class _Graph(NamedTuple):
    of_component: tuple[tuple[int, ...], ...]  # component -> its relations' positions
    reading_sensor: tuple[tuple[int, ...], ...]  # sensor -> positions reading its node
    reading: tuple[tuple[tuple[int, bool], ...], ...]  # relation id -> (reader, sensed)


_GRAPHS: dict = {}


def _graph(model: CompiledModel) -> _Graph:
    """Who reads what (cached per model): the edges `plan` walks."""
    hit = _GRAPHS.get(id(model))
    if hit is not None and hit[0] is model:
        return hit[1]
    comps = [[] for _ in model.component_names]
    sensors = [set() for _ in model.sensor_names]
    reading = [[] for _ in model.relations]
    for pos, spec in enumerate(model.relations):
        comps[spec.component].append(pos)
        for src in spec.sources:
            for s in src.sensors:
                sensors[s].add(pos)
            for j in src.relations:
                reading[j].append((pos, bool(src.sensors)))
    if len(_GRAPHS) >= 8:
        _GRAPHS.pop(next(iter(_GRAPHS)))
    out = _Graph(
        tuple(map(tuple, comps)),
        tuple(tuple(sorted(s)) for s in sensors),
        tuple(map(tuple, reading)),
    )
    _GRAPHS[id(model)] = (model, out)
    return out


def schedule(model: CompiledModel, masks: np.ndarray, complete: bool = False) -> Schedule:
    """Bases and composed pairs for candidate masks [n_candidates, n_objects].

    `complete=True` (trials with every reading finite) uses the local closures of
    `plan(..., complete=True)` and composes nothing: the pair argument needs the
    closures of the default plan (under a pair, a node whose sensor a suspends falls
    back on messages b changed, which b's complete closure omits).
    """
    masks = np.asarray(masks, dtype=bool)
    single = {}  # object id -> candidate index of that single
    for i, m in enumerate(masks):
        on = np.flatnonzero(m)
        if on.size == 1:
            single.setdefault(int(on[0]), i)
    base_of: dict[int, int] = {}
    bases: list[Plan] = []
    pairs: list[tuple[int, int, int]] = []  # (candidate, object a, object b)
    for i, m in enumerate(masks):
        on = np.flatnonzero(m)
        if not complete and on.size == 2 and all(int(o) in single for o in on):
            pairs.append((i, int(on[0]), int(on[1])))
        else:
            base_of[i] = len(bases)
            bases.append(plan(model, m, complete))
    rows = [0] * len(masks)
    for i, b in base_of.items():
        rows[i] = b
    composed = []
    for k, (i, oa, ob) in enumerate(pairs):
        a, b = base_of[single[oa]], base_of[single[ob]]
        pa, pb = bases[a], bases[b]
        joint = tuple(sorted(set(pa.relations) & set(pb.relations)))
        nodes = tuple(sorted(set(pa.nodes) & set(pb.nodes)))
        composed.append(Composed(a, b, joint, nodes))
        rows[i] = len(bases) + k
    return Schedule(tuple(bases), tuple(composed), tuple(rows))


_SCHEDULES: dict = {}
_SCHEDULES_MAX = 64


def cached_schedule(model: CompiledModel, masks: np.ndarray, complete: bool = False) -> Schedule:
    """`schedule`, cached per model structure and candidate set (bounded)."""
    key = (model.relations, model.slots, model.sensor_node, masks.tobytes(), masks.shape, complete)
    if key not in _SCHEDULES:
        if len(_SCHEDULES) >= _SCHEDULES_MAX:
            _SCHEDULES.pop(next(iter(_SCHEDULES)))
        _SCHEDULES[key] = schedule(model, masks, complete)
    return _SCHEDULES[key]


def composes(masks: np.ndarray) -> bool:
    """Whether `schedule` would compose pairs: a two-object candidate whose two singles
    are candidates too."""
    masks = np.asarray(masks, dtype=bool)
    count = masks.sum(axis=1)
    singles = masks[count == 1].any(axis=0)
    pairs = masks[count == 2]
    return bool(pairs.size) and bool(np.any(np.all(~pairs | singles, axis=1)))


def best_schedule(model: CompiledModel, masks: np.ndarray) -> tuple[Schedule, Schedule]:
    """(for trials with all readings finite, for any trial): the complete-readings
    schedule when it is the smaller one (no pairs to compose), else the default."""
    default = cached_schedule(model, masks)
    if default.composed:
        return default, default
    complete = cached_schedule(model, masks, complete=True)
    return (complete if complete.units < default.units else default), default


def _pack(model: CompiledModel, rejects: Mapping[int, Array], base: list[Array] | None, batch):
    """uint32 words [W, B]: bit v of a node's verdict; nodes absent from `rejects` are
    taken from `base` (packed words) or are 0."""
    n_words = -(-model.n_nodes // 32)
    words = []
    for w in range(n_words):
        keep = np.uint32(0)
        acc = jnp.zeros((batch,), jnp.uint32)
        for v in range(32 * w, min(32 * w + 32, model.n_nodes)):
            if v in rejects:
                acc = acc | (rejects[v].astype(jnp.uint32) << np.uint32(v % 32))
            else:
                keep |= np.uint32(1 << (v % 32))
        if base is not None:
            acc = acc | (base[w] & keep)
        words.append(acc)
    return jnp.stack(words)


def _node_mask(model: CompiledModel, nodes) -> np.ndarray:
    """Packed uint32 [W] with the bits of `nodes` set."""
    out = np.zeros(-(-model.n_nodes // 32), np.uint32)
    for v in nodes:
        out[v // 32] |= np.uint32(1 << (v % 32))
    return out


@eqx.filter_jit
def isolate(
    model: CompiledModel,
    readings: Array,
    params: Mapping[str, Mapping[str, Array]],
    sched: Schedule,
    test: AbstractConsistencyTest,
    table: Array,
) -> Array:
    """[batch, n_candidates] bool: every node consistent under that candidate.

    readings: [batch, n_sensors]; params: {component: {field: [batch, ...]}};
    table: [max_dof, n_nodes] thresholds (`scs_jax.modes.threshold_table`).
    """
    model, params = cast(model, readings.dtype), cast(params, readings.dtype)
    lanes = Lanes(model, params, readings, test, table)
    batch = readings.shape[0]
    # Relations first (each candidate's changes, in schedule order), then every node
    # test at once, then verdicts.
    base: dict = {}
    lanes.relations(range(len(model.relations)), (), base)
    requests = [(v, (), base) for v in range(model.n_nodes)]
    stores = []
    for pl in sched.bases:
        store = ChainMap({}, base)
        lanes.relations(pl.relations, pl.suspended, store)
        stores.append(store.maps[0])
        requests += [(v, pl.suspended, store) for v in pl.nodes]
    joint = []
    for k, c in enumerate(sched.composed):
        if c.nodes:
            off = tuple(sorted(set(sched.bases[c.a].suspended) | set(sched.bases[c.b].suspended)))
            store = ChainMap({}, stores[c.a], stores[c.b], base)
            lanes.relations(c.relations, off, store)
            joint.append((k, len(requests), len(c.nodes)))
            requests += [(v, off, store) for v in c.nodes]
    rej = iter([lanes.reject(*r) for r in requests])
    nom = _pack(model, {v: next(rej) for v in range(model.n_nodes)}, None, batch)
    packed, bad = [], []
    for pl in sched.bases:
        mine = {v: next(rej) for v in pl.nodes}
        if sched.composed:
            packed.append(_pack(model, mine, nom, batch))
        # A single's verdict: its own nodes' rejects, or a nominal reject elsewhere.
        # (Reducing its packed words instead made XLA fuse the nominal packing into
        # every candidate: 2/3 of the kernel's time in the profile; docs/
        # results_throughput.md, row "singles' verdicts without re-packing".)
        b = jnp.any((nom & ~_node_mask(model, pl.nodes)[:, None]) != 0, axis=0)
        for r in mine.values():
            b = b | r
        bad.append(b)
    bad = jnp.stack(bad)
    if sched.composed:
        ia = np.array([c.a for c in sched.composed])
        ib = np.array([c.b for c in sched.composed])
        na = np.stack([_node_mask(model, p.nodes) for p in sched.bases])[:, :, None]
        ma, mb = na[ia] & ~na[ib], na[ib] & ~na[ia]
        mn = ~(na[ia] | na[ib])
        words = jnp.stack(packed)
        either = (words[ia] & ma) | (words[ib] & mb) | (nom[None] & mn)
        pair_bad = jnp.any(either != 0, axis=1)
        if joint:
            rows = np.array([k for k, _, _ in joint])
            joint_bad = []
            for _, _, n in joint:
                r = next(rej)
                for _ in range(n - 1):
                    r = r | next(rej)
                joint_bad.append(r)
            pair_bad = pair_bad.at[rows].set(pair_bad[rows] | jnp.stack(joint_bad))
        bad = jnp.concatenate([bad, pair_bad])
    return ~bad[np.asarray(sched.rows)].T
